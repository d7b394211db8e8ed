"""Gabor channels as the Gabor CHO of the FDA's LCD_CT toolbox builds them.

LCD_CT (``gabor_cho_2d.m``, R. Zeng 2022) tiles frequency with octave bands: band b
(b = 0 … n_bands − 1) spans ``[f_b/2, f_b]`` with ``f_b = f_max / 2ᵇ`` (``f_max = 1/8``
cycles/pixel). Its channels, for every orientation ``θ_k = kπ/n_orientations`` and phase φ,
are the spatial Gabor functions

    u_{b,k,φ}(x, y) = exp(−4 ln2 · r² / w_b²) · cos(2π f_c,b (x cos θ_k + y sin θ_k) + φ),

    f_c,b = (f_b + f_b/2)/2 = ¾ f_b       (the band's centre, cycles/pixel),
    Δf_b = f_b − f_b/2 = f_b/2            (the band's width),
    w_b = 4 ln2 / (π Δf_b)                (the envelope's FWHM in pixels),

with ``r² = x² + y²``, ``x`` the column and ``y`` the row offset from the centre (``y`` grows
downwards, as a row index does). A Gaussian envelope of spatial FWHM ``w`` has a frequency
FWHM ``4 ln2/(π w)``, so each channel's frequency profile is a Gaussian of FWHM ``Δf_b`` about
``±f_c,b`` along θ_k: the band. The channels are not normalised (as in LCD_CT; a CHO's SNR does
not depend on the channels' scale). LCD_CT's defaults: 4 bands, 4 orientations, phase 0, i.e.
16 channels with centre frequencies 3/32, 3/64, 3/128, 3/256 cycles/pixel.

Channels are ordered as LCD_CT stores them: band by band, within a band orientation by
orientation, within an orientation phase by phase (channel index
``p + n_phases·(k + n_orientations·b)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from .laguerre_gauss import _center, _shape

#: LCD_CT's defaults: octave bands, orientations, phases (radians), upper band edge (cycles/px).
GABOR_DEFAULTS = {"n_bands": 4, "n_orientations": 4, "phases": (0.0,), "f_max": 1.0 / 8.0}


def _count(name: str, value: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def gabor_parameters(n_bands: int = 4, f_max: float = 1.0 / 8.0) -> tuple[np.ndarray, np.ndarray]:
    """Centre frequencies ``f_c,b`` (cycles/pixel) and envelope FWHMs ``w_b`` (pixels) per band.

    ``f_c,b = ¾ f_max/2ᵇ`` and ``w_b = 4 ln2/(π · f_max/2ᵇ⁺¹)`` (module docstring).
    """
    n_bands = _count("n_bands", n_bands)
    if not (math.isfinite(f_max) and 0 < f_max <= 0.5):
        raise ValueError(f"f_max must be in (0, 0.5] cycles/pixel; got {f_max}")
    upper = f_max / 2.0 ** np.arange(n_bands, dtype=np.float64)
    lower = upper / 2.0
    centre = (upper + lower) / 2.0
    fwhm = 4.0 * math.log(2.0) / (math.pi * (upper - lower))
    return centre, fwhm


def gabor_2d(
    shape: int | Sequence[int],
    *,
    n_bands: int = 4,
    n_orientations: int = 4,
    phases: float | Sequence[float] = (0.0,),
    f_max: float = 1.0 / 8.0,
    center: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """LCD_CT's Gabor channels ``Tensor[n_bands·n_orientations·n_phases, H, W]`` (float64).

    Args:
        shape: ``H`` (square) or ``(H, W)``.
        n_bands: octave bands (LCD_CT ``nband``, default 4).
        n_orientations: orientations ``θ_k = kπ/n`` (LCD_CT ``ntheta``, default 4).
        phases: phase φ or phases in radians (LCD_CT ``phase``, default 0).
        f_max: upper edge of the first (highest) band, cycles/pixel (LCD_CT: 1/8).
        center: ``(row, col)`` of the channels in pixel-index units; default the image centre
            ``((H − 1)/2, (W − 1)/2)``, where LCD_CT centres them and as
            :func:`~torchstereo.channels.laguerre_gauss_2d` does.

    The formula is in the module docstring; channel order band, orientation, phase.

    Example:
        >>> from torchstereo.channels import gabor_2d
        >>> gabor_2d(65).shape  # LCD_CT's 4 bands × 4 orientations × 1 phase
        torch.Size([16, 65, 65])
    """
    shape = _shape(shape, 2)
    n_orientations = _count("n_orientations", n_orientations)
    phase_list = [phases] if isinstance(phases, int | float) else list(phases)
    if not phase_list or not all(
        not isinstance(p, bool) and isinstance(p, int | float) and math.isfinite(p)
        for p in phase_list
    ):
        raise ValueError(
            f"phases must be a finite number or a non-empty list of them; got {phases!r}"
        )
    centre_frequency, fwhm = gabor_parameters(n_bands, f_max)
    cy, cx = _center(center, shape)
    y = (np.arange(shape[0], dtype=np.float64) - cy)[:, None]
    x = (np.arange(shape[1], dtype=np.float64) - cx)[None, :]
    r2 = x * x + y * y
    theta = np.arange(n_orientations, dtype=np.float64) * (math.pi / n_orientations)
    out = np.empty(
        (len(centre_frequency) * n_orientations * len(phase_list), *shape), dtype=np.float64
    )
    index = 0
    for fc, ws in zip(centre_frequency, fwhm, strict=True):
        envelope = np.exp(-4.0 * math.log(2.0) * r2 / ws**2)
        for angle in theta:
            along = x * math.cos(angle) + y * math.sin(angle)
            for phase in phase_list:
                out[index] = envelope * np.cos(2.0 * math.pi * fc * along + float(phase))
                index += 1
    return torch.from_numpy(out).to(dtype=dtype, device=device)

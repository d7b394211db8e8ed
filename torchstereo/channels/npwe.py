"""The non-prewhitening matched filter with an eye filter (NPWE), as LCD_CT's ``npwe_2d.m``.

The NPWE observer filters the image ``g`` and the expected signal ``Δ`` with an eye filter
``E(f)`` and correlates them (Burgess, JOSA A 11:1237, 1994):

    t(g) = Σ_f E(f)² · Re(Δ̂(f)* ĝ(f))  ∝  wᵀg,      w = Re F⁻¹[E² · FΔ],

``F`` the 2D DFT over the last two axes (``torch.fft.fft2``), so the image-space template is
``w`` (:func:`npwe_template`) and the decision variable is the inner product ``wᵀg``
(:func:`linear_decision_variables`). With ``E ≡ 1`` this is the non-prewhitening matched
filter (NPW), ``w = Δ``.

The eye filter of LCD_CT (after Burgess 1994 and Richard et al., Med. Phys. 35, 2008):

    E(f) = f^n · exp(−c f²),     f in cycles/degree of visual angle,  n = 1.3,  c = 0.04 deg²,

which peaks at ``f = √(n/(2c)) ≈ 4.03`` cycles/degree. A frequency of ``ν`` cycles/pixel on
the display is ``f = ν / pixel_size · mm_per_degree`` cycles/degree; LCD_CT's display has
128 pixels in 54 mm (``pixel_size = 54/128`` mm) seen from 50 cm, where one degree spans
``1/0.1146 ≈ 8.726`` mm (LCD_CT's rounding of ``500 mm · π/180 = 8.727`` mm).

Frequency grids (:func:`eye_filter_2d`, ``grid=``): ``"dft"`` samples E at the DFT
frequencies ``ν = k/N`` (``numpy.fft.fftfreq``; E(0) = 0); ``"lcd_ct"`` at LCD_CT's grid
``ν_k = (k − (N − 1)/2)/(N − 1)`` in centred order, which is the DFT's scaled by ``N/(N − 1)``
for odd N (and half a bin off it for even N). Either way the filter is returned in DFT order
(zero frequency at ``[0, 0]``, as ``torch.fft.fft2`` lays out its output).

LCD_CT's decision variables are ``H·W · wᵀg`` with the eye filter and ``wᵀg/(H·W)`` without
it (its ``eyeflt = 1/(H·W)``); the scale does not change an SNR or an AUC.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from .laguerre_gauss import _shape

#: LCD_CT's eye filter and display (``npwe_2d.m``).
EYE_FILTER_DEFAULTS = {
    "exponent": 1.3,
    "c": 0.04,
    "pixel_size": 54.0 / 128.0,
    "mm_per_degree": 1.0 / 0.1146,
}
#: Frequency grids of :func:`eye_filter_2d`.
EYE_FILTER_GRIDS = ("dft", "lcd_ct")


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0; got {value!r}")
    return float(value)


def _axis_frequencies(n: int, grid: str) -> np.ndarray:
    """Cycles/pixel on an axis of ``n`` pixels, in DFT order."""
    if grid == "dft":
        return np.fft.fftfreq(n)
    if n < 2:
        raise ValueError(f"grid='lcd_ct' needs at least 2 pixels per axis; got {n}")
    centred = (np.arange(n, dtype=np.float64) - (n - 1) / 2.0) / (n - 1)
    return np.fft.ifftshift(centred)


def eye_filter(
    frequency: np.ndarray | Tensor | float, *, exponent: float = 1.3, c: float = 0.04
) -> np.ndarray:
    """``E(f) = f^n exp(−c f²)`` (float64) at radial frequencies ``f`` ≥ 0 in cycles/degree."""
    _positive("exponent", exponent)
    _positive("c", c)
    f = np.asarray(frequency, dtype=np.float64)
    if bool((f < 0).any()):
        raise ValueError("frequency must be radial frequencies >= 0 (cycles/degree)")
    return f**exponent * np.exp(-c * f * f)


def eye_filter_2d(
    shape: int | Sequence[int],
    *,
    exponent: float = 1.3,
    c: float = 0.04,
    pixel_size: float = 54.0 / 128.0,
    mm_per_degree: float = 1.0 / 0.1146,
    grid: str = "dft",
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """The eye filter ``E [H, W]`` sampled on an image's DFT frequencies, in DFT order.

    ``E = f^n exp(−c f²)`` with ``f = |ν| / pixel_size · mm_per_degree`` cycles/degree for
    the frequency ``ν`` (cycles/pixel) of each DFT coefficient (module docstring).

    Args:
        shape: ``H`` or ``(H, W)`` of the images.
        exponent: ``n`` (LCD_CT: 1.3).
        c: ``c`` in degree² (LCD_CT: 0.04; peak at √(n/(2c)) cycles/degree).
        pixel_size: display pixel pitch in mm (LCD_CT: 54/128).
        mm_per_degree: display length, mm, that one degree of visual angle spans at the
            viewing distance (LCD_CT: 1/0.1146, i.e. 50 cm).
        grid: ``"dft"`` (the DFT frequencies, default) or ``"lcd_ct"`` (LCD_CT's grid, to
            reproduce its numbers).
    """
    shape = _shape(shape, 2)
    if grid not in EYE_FILTER_GRIDS:
        raise ValueError(f"grid must be one of {EYE_FILTER_GRIDS}; got {grid!r}")
    scale = _positive("mm_per_degree", mm_per_degree) / _positive("pixel_size", pixel_size)
    fy = _axis_frequencies(shape[0], grid)[:, None] * scale
    fx = _axis_frequencies(shape[1], grid)[None, :] * scale
    out = eye_filter(np.sqrt(fx * fx + fy * fy), exponent=exponent, c=c)
    return torch.from_numpy(out).to(dtype=dtype, device=device)


def _as_float64(name: str, value) -> tuple[Tensor, bool]:
    """``value`` as a float64 tensor, and whether it came as a NumPy array (or other array)."""
    if isinstance(value, Tensor):
        return value.detach().to(torch.float64), False
    array = np.asarray(value)
    if not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise ValueError(f"{name} must be a real array or tensor; got dtype {array.dtype}")
    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float64)), True


def npwe_template(mean_difference, eye_filter: Tensor | np.ndarray | None = None):
    """The image-space NPWE template ``w = Re F⁻¹[E² · FΔ]`` (float64).

    Args:
        mean_difference: ``Δ [..., H, W]``: the expected signal (mean of the signal-present
            minus mean of the signal-absent images); leading axes (views) are kept.
        eye_filter: ``E [H, W]`` in DFT order (:func:`eye_filter_2d`), or ``None`` for the
            NPW observer (``E ≡ 1``, ``w = Δ``).

    Returns:
        ``w`` with the shape of ``Δ``; a NumPy array for NumPy input, else a tensor.
    """
    delta, numpy_out = _as_float64("mean_difference", mean_difference)
    if delta.ndim < 2:
        raise ValueError(f"mean_difference must be [..., H, W]; got shape {tuple(delta.shape)}")
    if eye_filter is None:
        w = delta.clone()
    else:
        e, _ = _as_float64("eye_filter", eye_filter)
        if tuple(e.shape) != tuple(delta.shape[-2:]):
            raise ValueError(
                f"eye_filter must be [H, W] = {tuple(delta.shape[-2:])} like the images' last "
                f"two axes; got {tuple(e.shape)}"
            )
        e = e.to(delta.device)
        w = torch.fft.ifft2(e * e * torch.fft.fft2(delta)).real.contiguous()
    return w.numpy() if numpy_out else w


def linear_decision_variables(template, images):
    """Decision variables ``t_b = wᵀ g_b`` (float64) of a linear observer.

    Args:
        template: ``w``, of shape ``S`` (e.g. ``[H, W]`` or ``[views, H, W]``).
        images: ``g [B, *S]``.

    Returns:
        ``t [B]``; a NumPy array for a NumPy template, else a tensor.
    """
    w, numpy_out = _as_float64("template", template)
    g, _ = _as_float64("images", images)
    if tuple(g.shape[1:]) != tuple(w.shape) or g.ndim != w.ndim + 1:
        raise ValueError(
            f"images must be [B, *{tuple(w.shape)}] for a template of shape {tuple(w.shape)}; "
            f"got {tuple(g.shape)}"
        )
    t = g.reshape(g.shape[0], -1) @ w.to(g.device).reshape(-1)
    return t.numpy() if numpy_out else t

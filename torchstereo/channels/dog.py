"""Sparse difference-of-Gaussians (S-DOG) channels as the DoG CHO of LCD_CT builds them.

LCD_CT's ``dog_cho_2d.m`` (R. Zeng 2022, after Abbey & Barrett, JOSA A 18:473, 2001) defines
radially symmetric channels by their frequency profiles

    C_j(ρ) = exp(−½ (ρ/(Q σ_j))²) − exp(−½ (ρ/σ_j)²),     σ_j = σ₀ α^(j−1),   j = 1 … n,

ρ in cycles/pixel, with the sparse set σ₀ = 0.015, α = 2, Q = 2, n = 3 (its dense set is
σ₀ = 0.005, α = 1.4, Q = 1.67, n = 10). Two samplings of the spatial channels:

- ``sampling="dft"`` (LCD_CT's): the inverse DFT of C_j sampled on LCD_CT's frequency grid
  ``f_k = (k − (N − 1)/2)/N`` (k = 0 … N − 1 on an axis of N pixels), at the offsets
  ``d = pixel − centre``:

      u_j(d) = (1/(H W)) Σ_{k,l} C_j(f_k, f_l) · exp(2πi (f_k d_row + f_l d_col)),

  which is real (the grid is symmetric about 0) and, for odd N with the centred channels,
  equals LCD_CT's ``fftshift(ifft2(ifftshift(C)))`` (its ROIs are ``2·round(n/2) + 1`` pixels
  wide, odd). For even N LCD_CT's grid is half a bin off the DFT's, so its spatial channels
  carry a phase ramp and are complex; this sum is the real, centred channel instead. The
  channels are periodic images of the continuous ones, truncated to |f| ≤ ½.
- ``sampling="analytic"``: the exact inverse Fourier transform over the plane
  (``exp(−ρ²/(2s²))`` ↦ ``2πs²·exp(−2π²s²r²)``), sampled at the pixel centres, as the dense
  channels of :func:`~torchstereo.channels.dense_dog_2d` are. No wrap-around, no band limit.

The project's :func:`~torchstereo.channels.dense_dog_2d` indexes ``σ_j = σ₀ αʲ`` (j = 1 … n),
one step of α above LCD_CT's ``σ₀ α^(j−1)``: ``dense_dog_2d(sigma0=s)`` equals
``sparse_dog_2d(sigma0=s·α, sampling="analytic")`` with the same α, Q and n.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from .laguerre_gauss import _center, _shape, centred_radius_squared

#: LCD_CT's DoG parameter sets (``dog_cho_2d.m``): sparse and dense.
SPARSE_DOG = {"n_channels": 3, "sigma0": 0.015, "alpha": 2.0, "q": 2.0}
DENSE_DOG_LCD_CT = {"n_channels": 10, "sigma0": 0.005, "alpha": 1.4, "q": 1.67}
#: How the spatial DoG channels are sampled (module docstring).
DOG_SAMPLINGS = ("dft", "analytic")


def dog_sigmas(n_channels: int, sigma0: float, alpha: float) -> np.ndarray:
    """``σ_j = σ₀ α^(j−1)``, j = 1 … n (cycles/pixel), LCD_CT's indexing."""
    if isinstance(n_channels, bool) or int(n_channels) != n_channels or n_channels < 1:
        raise ValueError(f"n_channels must be a positive integer; got {n_channels!r}")
    return sigma0 * alpha ** np.arange(int(n_channels), dtype=np.float64)


def dog_frequency_response(
    frequency: np.ndarray | Tensor,
    *,
    n_channels: int = 3,
    sigma0: float = 0.015,
    alpha: float = 2.0,
    q: float = 2.0,
) -> np.ndarray:
    """``C_j(ρ)`` ``[n, *frequency.shape]`` (float64) at radial frequencies ρ (cycles/pixel)."""
    _check_dog(sigma0, alpha, q)
    rho = np.asarray(frequency, dtype=np.float64)
    sig = dog_sigmas(n_channels, sigma0, alpha).reshape(-1, *([1] * rho.ndim))
    return np.exp(-0.5 * (rho / (q * sig)) ** 2) - np.exp(-0.5 * (rho / sig) ** 2)


def _check_dog(sigma0: float, alpha: float, q: float) -> None:
    for name, value, low in (("sigma0", sigma0, 0.0), ("alpha", alpha, 1.0), ("q", q, 1.0)):
        if isinstance(value, bool) or not (math.isfinite(value) and value > low):
            raise ValueError(f"{name} must be a finite number > {low:g}; got {value}")


def lcd_ct_frequencies(n: int) -> np.ndarray:
    """LCD_CT's DoG frequency grid on an axis of ``n`` pixels: ``(k − (n − 1)/2)/n``."""
    return (np.arange(n, dtype=np.float64) - (n - 1) / 2.0) / n


def _dft_gaussian(s: float, shape: tuple[int, int], center: tuple[float, float]) -> np.ndarray:
    """``(1/(HW)) Σ exp(−|f|²/(2s²)) exp(2πi f·d)`` on LCD_CT's grid: separable, real."""
    axes = []
    for n, c in zip(shape, center, strict=True):
        f = lcd_ct_frequencies(n)
        d = np.arange(n, dtype=np.float64) - c
        weight = np.exp(-0.5 * (f / s) ** 2)
        axes.append(np.cos(2.0 * math.pi * np.outer(d, f)) @ weight / n)
    return np.outer(axes[0], axes[1])


def sparse_dog_2d(
    shape: int | Sequence[int],
    *,
    n_channels: int = 3,
    sigma0: float = 0.015,
    alpha: float = 2.0,
    q: float = 2.0,
    sampling: str = "dft",
    center: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """LCD_CT's S-DOG channels ``Tensor[n, H, W]`` (float64) in the spatial domain.

    Channel j is the inverse transform of ``C_j(ρ) = exp(−½(ρ/(Qσ_j))²) − exp(−½(ρ/σ_j)²)``,
    ``σ_j = σ₀α^(j−1)`` cycles/pixel (module docstring; LCD_CT's dense set is
    ``n_channels=10, sigma0=0.005, alpha=1.4, q=1.67``).

    Args:
        shape: ``H`` or ``(H, W)``.
        n_channels, sigma0, alpha, q: the channel count and parameters (defaults: LCD_CT's
            sparse set, 3 channels, σ₀ = 0.015, α = 2, Q = 2).
        sampling: ``"dft"`` (LCD_CT's periodic, band-limited channels; default) or
            ``"analytic"`` (the continuous inverse transform sampled at pixel centres).
        center: ``(row, col)`` in pixel-index units (default: the image centre
            ``((H−1)/2, (W−1)/2)``, where LCD_CT centres them).
    """
    shape = _shape(shape, 2)
    _check_dog(sigma0, alpha, q)
    if sampling not in DOG_SAMPLINGS:
        raise ValueError(f"sampling must be one of {DOG_SAMPLINGS}; got {sampling!r}")
    sigmas = dog_sigmas(n_channels, sigma0, alpha)
    c = _center(center, shape)
    out = np.empty((len(sigmas), *shape), dtype=np.float64)
    if sampling == "dft":
        for j, s in enumerate(sigmas):
            out[j] = _dft_gaussian(q * s, shape, c) - _dft_gaussian(s, shape, c)
    else:
        r2 = centred_radius_squared(shape, c)
        for j, s in enumerate(sigmas):
            wide, narrow = q * s, s
            out[j] = 2 * math.pi * wide**2 * np.exp(-2 * math.pi**2 * wide**2 * r2) - (
                2 * math.pi * narrow**2 * np.exp(-2 * math.pi**2 * narrow**2 * r2)
            )
    return torch.from_numpy(out).to(dtype=dtype, device=device)

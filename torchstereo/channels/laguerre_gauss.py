"""Laguerre–Gauss channels in 1, 2 and 3 dimensions, and their closed-form Gaussian responses.

The 2D Laguerre–Gauss (LG) channels of Barrett et al. (JOSA A 15:1520, 1998) and Gallas &
Barrett (JOSA A 20:1725, 2003), centred on the signal position r₀,

    u_j(r) = (√2 / a) · exp(−π|r − r₀|²/a²) · L_j(2π|r − r₀|²/a²),     j = 0, 1, …

(``a`` the channel width, ``L_j`` the Laguerre polynomial) are orthonormal over the plane.
Their d-dimensional analogue uses the generalised Laguerre polynomial ``L_j^(α)`` with
``α = d/2 − 1``,

    u_j(r) = N_j · exp(−t/2) · L_j^(α)(t),   t = 2π|r − r₀|²/a²,
    N_j⁻² = aᵈ 2^(−d/2) Γ(j + α + 1) / (Γ(d/2) · j!),

which is orthonormal over ℝᵈ (d = 2 gives the formula above; d = 3 gives the 3D LG channels
of the vCHO; d = 1 gives the even Hermite functions, used here as depth channels).

Channels are sampled at pixel centres (unit pixels), so their sampled inner products approach
δ_jk when ``a`` spans several pixels and the image holds the channel's support.

Coordinates are voxel-index units, as for the signals of ``torchstereo.volumes``
(``Gaussian2D``, ``Gaussian3D``): the pixel (voxel) with index ``k`` sits at ``k``, so the
same ``center`` puts channels and signal at one place. ``center`` is ``(y, x)`` in 2D and
``(z, y, x)`` in 3D, and defaults to the image (cube) centre ``(n − 1)/2`` per axis (the
world origin of docs/design.md, Geometry conventions; between pixels when ``n`` is even).

For a Gaussian ``A·exp(−|r − r₀|²/(2s²))`` centred on the channels, the channel response is

    v_j = N_j · A · aᵈ 2^(−d/2) / Γ(d/2) · Γ(j + α + 1)/j! · (p − 1)ʲ / p^(j + α + 1),
    p = 1/2 + a²/(4π s²)

(from ∫₀^∞ e^(−pt) t^α L_j^(α)(t) dt = Γ(j + α + 1)/j! · (p − 1)ʲ/p^(j + α + 1)), see
:func:`gaussian_response`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from scipy import special
from torch import Tensor

from torchstereo._validate import as_size


def _shape(shape: int | Sequence[int], ndim: int, name: str = "shape") -> tuple[int, ...]:
    """``shape`` as ``ndim`` positive ints (an int: the same on every axis), as volume sizes."""
    return as_size(shape, ndim=ndim, name=name)


def _center(center: Sequence[float] | None, shape: Sequence[int]) -> tuple[float, ...]:
    """Centre in voxel-index units; ``None``: the middle ``(n − 1)/2`` of every axis."""
    if center is None:
        return tuple((n - 1) / 2.0 for n in shape)
    c = tuple(float(v) for v in center)
    if len(c) != len(shape) or not all(math.isfinite(v) for v in c):
        raise ValueError(f"center must be {len(shape)} finite coordinates; got {center}")
    return c


def _check_channels_width(n_channels: int, width: float) -> None:
    if isinstance(n_channels, bool) or int(n_channels) != n_channels or n_channels < 1:
        raise ValueError(f"n_channels must be a positive integer; got {n_channels!r}")
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"width must be a positive channel width in pixels; got {width}")


def centred_radius_squared(shape: Sequence[int], center: Sequence[float]) -> np.ndarray:
    """``|k − c|²`` at the pixels ``k`` of an array of ``shape``, ``c`` in index units (float64)."""
    axes = [np.arange(n, dtype=np.float64) - c for n, c in zip(shape, center, strict=True)]
    grids = np.meshgrid(*axes, indexing="ij")
    return sum(g * g for g in grids)


def _log_norm(j: np.ndarray, width: float, ndim: int) -> np.ndarray:
    """log N_j for the d-dimensional orthonormal LG functions."""
    alpha = ndim / 2.0 - 1.0
    log_inv_sq = (
        ndim * math.log(width)
        - ndim / 2.0 * math.log(2.0)
        + special.gammaln(j + alpha + 1.0)
        - special.gammaln(ndim / 2.0)
        - special.gammaln(j + 1.0)
    )
    return -0.5 * log_inv_sq


def laguerre_gauss(
    n_channels: int,
    width: float,
    shape: Sequence[int],
    *,
    center: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """d-dimensional orthonormal LG channels ``Tensor[n_channels, *shape]`` (d = len(shape)).

    See the module docstring for the formula. ``width`` is ``a`` in pixels.
    """
    ndim = len(tuple(shape))
    if ndim not in (1, 2, 3):
        raise ValueError(f"shape must have 1, 2 or 3 dimensions; got {tuple(shape)}")
    shape = _shape(shape, ndim)
    _check_channels_width(n_channels, width)
    r2 = centred_radius_squared(shape, _center(center, shape))
    t = 2.0 * math.pi * r2 / width**2
    alpha = ndim / 2.0 - 1.0
    j = np.arange(n_channels, dtype=np.float64)
    norm = np.exp(_log_norm(j, width, ndim))
    out = np.empty((n_channels, *shape), dtype=np.float64)
    envelope = np.exp(-0.5 * t)
    for k in range(n_channels):
        out[k] = norm[k] * envelope * special.eval_genlaguerre(k, alpha, t)
    return torch.from_numpy(out).to(dtype=dtype, device=device)


def laguerre_gauss_2d(
    n_channels: int,
    width: float,
    shape: int | Sequence[int],
    *,
    center: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """2D LG channels ``Tensor[n, H, W]``: ``u_j = (√2/a)·exp(−πr²/a²)·L_j(2πr²/a²)``.

    Args:
        n_channels: number of channels ``n`` (orders ``j = 0 … n − 1``).
        width: channel width ``a`` in pixels.
        shape: ``H`` (square) or ``(H, W)``.
        center: ``(y, x)`` of the signal in pixel-index units (default: image centre).

    Example:
        >>> from torchstereo.channels import laguerre_gauss_2d
        >>> u = laguerre_gauss_2d(5, 12.0, 64)
        >>> u.shape
        torch.Size([5, 64, 64])
        >>> round(float((u[0] * u[0]).sum()), 6)  # orthonormal when sampled finely enough
        1.0
    """
    return laguerre_gauss(
        n_channels, width, _shape(shape, 2), center=center, dtype=dtype, device=device
    )


def laguerre_gauss_3d(
    n_channels: int,
    width: float,
    shape: int | Sequence[int],
    *,
    center: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """3D LG channels ``Tensor[n, D, H, W]`` (generalised Laguerre ``L_j^(1/2)``; orthonormal).

    ``shape`` is ``D`` (cube) or ``(D, H, W)``; ``center`` is ``(z, y, x)``.
    """
    return laguerre_gauss(
        n_channels, width, _shape(shape, 3), center=center, dtype=dtype, device=device
    )


def laguerre_gauss_1d(
    n_channels: int,
    width: float,
    length: int,
    *,
    center: float | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """1D even LG functions ``Tensor[n, length]`` (``L_j^(−1/2)``: the even Hermite functions).

    Used as depth channels of the msCHO_c; ``center`` is the z coordinate of the signal.
    """
    return laguerre_gauss(
        n_channels,
        width,
        _shape(length, 1, "length"),
        center=None if center is None else (center,),
        dtype=dtype,
        device=device,
    )


def gaussian_response(
    n_channels: int, width: float, sigma: float, *, amplitude: float = 1.0, ndim: int = 2
) -> Tensor:
    """Closed-form LG channel responses ``Tensor[n]`` (float64) of a centred Gaussian.

    ``v_j = ∫ u_j(r) · A exp(−|r|²/(2σ²)) dʳ`` over ℝᵈ (formula in the module docstring).

    Args:
        n_channels, width: the channels (``a`` in pixels).
        sigma: standard deviation of the Gaussian in pixels (variance σ²).
        amplitude: its peak value ``A``.
        ndim: 1, 2 or 3.
    """
    _check_channels_width(n_channels, width)
    if ndim not in (1, 2, 3):
        raise ValueError(f"ndim must be 1, 2 or 3; got {ndim}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a positive number of pixels; got {sigma}")
    alpha = ndim / 2.0 - 1.0
    j = np.arange(n_channels, dtype=np.float64)
    p = 0.5 + width**2 / (4.0 * math.pi * sigma**2)
    log_mag = (
        _log_norm(j, width, ndim)
        + ndim * math.log(width)
        - ndim / 2.0 * math.log(2.0)
        - special.gammaln(ndim / 2.0)
        + special.gammaln(j + alpha + 1.0)
        - special.gammaln(j + 1.0)
        - (j + alpha + 1.0) * math.log(p)
    )
    ratio = p - 1.0  # (p − 1)^j: sign alternates when p < 1 (channels wider than the signal)
    powers = np.power(ratio, j) if ratio != 0 else (j == 0).astype(np.float64)
    return torch.from_numpy(amplitude * np.exp(log_mag) * powers).to(torch.float64)


def gaussian_energy(sigma: float, *, amplitude: float = 1.0, ndim: int = 2) -> float:
    """``∫ (A exp(−|r|²/(2σ²)))² dʳ = A²(πσ²)^(d/2)``: the white-noise Hotelling SNR²·σ_n²."""
    return float(amplitude**2 * (math.pi * sigma**2) ** (ndim / 2.0))

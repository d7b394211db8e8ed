"""Parts of the anthropomorphic stereo observer the paper's discussion proposes (Section 4).

"Stereo angles for humans generally lie between 6–10 degrees … The output data would be
filtered through pre-defined channels from existing literature that account for frequencies
most sensitive to the human visual system." The observer is a pipeline configuration
(``experiment=anthropomorphic``: ``channels=dense_dog`` with internal noise, a stereo angle in
:data:`HUMAN_STEREO_ANGLES`); this module supplies its parts:

1. Channels tuned to human contrast sensitivity: the dense difference-of-Gaussians (D-DOG)
   channels of Abbey & Barrett (JOSA A 18:473, 2001), radially symmetric with frequency
   profiles

       C_j(ρ) = exp(−½ (ρ/(Q σ_j))²) − exp(−½ (ρ/σ_j)²),   σ_j = σ₀ αʲ,   j = 1 … n,

   ρ in cycles/pixel, with their parameters σ₀ = 0.005, α = 1.4, Q = 1.67, n = 10. The
   spatial channels are the exact inverse Fourier transforms (a Gaussian
   ``exp(−ρ²/(2s²))`` transforms to ``2πs²·exp(−2π²s²r²)``), sampled at pixel centres about
   the signal position, so no periodic wrap-around enters.
2. Stereo: the same channels applied to the left and right views (a stereo CHO,
   :class:`~torchstereo.channels.Channelizer`), with the rig's stereo angle in the human range
   6–10° (``render.beta``).
3. Internal noise, added to the channel covariance in proportion to its diagonal,

       K_int = ε · diag(K_v),       K_total = K_v + K_int,

   the "induced internal noise" model in which the internal noise of each channel is
   proportional to its variance due to the external (image) noise (Burgess & Colborne,
   JOSA A 5:617, 1988; used with D-DOG channels by Abbey & Barrett 2001). ε is a free
   parameter to be tuned against human data on images independent of the test set.
   :func:`internal_noise_covariance` gives K_int; :class:`InternalNoise` adds the same noise
   to channel outputs sample by sample, reproducibly per image, so that the empirical
   estimators and their exact intervals apply unchanged (the noise variance is then fixed
   from a given K_v, ``std = sqrt(ε·diag(K_v))``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchstereo._validate import batch_indices
from torchstereo.devices import to_device
from torchstereo.random import standard_normal

from .laguerre_gauss import _center, _shape, centred_radius_squared

#: Constant distinguishing internal-noise draws from every other random stream.
INTERNAL_NOISE_TAG = "internal-noise"
#: Human stereo-angle range (degrees) quoted in the paper's discussion.
HUMAN_STEREO_ANGLES = (6.0, 10.0)


def dense_dog_2d(
    shape: int | Sequence[int],
    *,
    n_channels: int = 10,
    sigma0: float = 0.005,
    alpha: float = 1.4,
    q: float = 1.67,
    center: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """D-DOG channels ``Tensor[n, H, W]`` of Abbey & Barrett (2001) in the spatial domain.

    Channel j (j = 1 … n) is the inverse Fourier transform of
    ``exp(−½(ρ/(Qσ_j))²) − exp(−½(ρ/σ_j)²)``, σ_j = σ₀αʲ cycles/pixel:
    ``u_j(r) = 2π(Qσ_j)²·exp(−2π²(Qσ_j)²r²) − 2πσ_j²·exp(−2π²σ_j²r²)``.
    Each channel sums to zero over the plane (no response to a uniform field).

    Args:
        shape: ``H`` or ``(H, W)``.
        n_channels, sigma0, alpha, q: channel count and parameters (frequencies in
            cycles/pixel; the defaults are those of Abbey & Barrett, for their viewing
            geometry).
        center: ``(y, x)`` in pixel-index units (default: image centre ``((H−1)/2, (W−1)/2)``).
    """
    shape = _shape(shape, 2)
    if isinstance(n_channels, bool) or int(n_channels) != n_channels or n_channels < 1:
        raise ValueError(f"n_channels must be a positive integer; got {n_channels!r}")
    for name, value, low in (("sigma0", sigma0, 0.0), ("alpha", alpha, 1.0), ("q", q, 1.0)):
        if not (math.isfinite(value) and value > low):
            raise ValueError(f"{name} must be a finite number > {low:g}; got {value}")
    r2 = torch.from_numpy(centred_radius_squared(shape, _center(center, shape)))
    sigmas = sigma0 * alpha ** torch.arange(1, n_channels + 1, dtype=torch.float64)

    def gaussian(s: Tensor) -> Tensor:
        s = s[:, None, None]
        return 2 * math.pi * s**2 * torch.exp(-2 * math.pi**2 * s**2 * r2)

    return (gaussian(q * sigmas) - gaussian(sigmas)).to(dtype=dtype, device=device)


def internal_noise_covariance(channel_covariance: Tensor, fraction: float) -> Tensor:
    """``K_int = ε·diag(K_v)`` (float64) for channel covariance ``K_v [n, n]``."""
    k = torch.as_tensor(channel_covariance, dtype=torch.float64)
    if k.ndim != 2 or k.shape[0] != k.shape[1]:
        raise ValueError(f"channel_covariance must be square [n, n]; got {tuple(k.shape)}")
    if not (math.isfinite(fraction) and fraction >= 0):
        raise ValueError(f"fraction (internal noise ε) must be ≥ 0; got {fraction}")
    return torch.diag(fraction * torch.diagonal(k))


class InternalNoise(nn.Module):
    """Add internal noise ``N(0, diag(std²))`` to channel outputs, reproducibly per image.

    Image i's noise depends only on ``(seed, stream, i, key)`` (its per-index generator of
    :mod:`torchstereo.random`, tagged :data:`INTERNAL_NOISE_TAG`), so runs split into batches
    or processes give the same result.

    Args:
        std: per-output standard deviation ``Tensor[n_outputs]`` (≥ 0); for the
            proportional model, ``sqrt(ε·diag(K_v))``.
        key: distinguishes independent internal-noise streams (non-negative int).
    """

    def __init__(self, *, std: Tensor, key: int = 0) -> None:
        super().__init__()
        s = torch.as_tensor(std, dtype=torch.float64).reshape(-1)
        if s.numel() < 1 or not bool(torch.isfinite(s).all()) or bool((s < 0).any()):
            raise ValueError("std must be a non-empty vector of finite values ≥ 0")
        if isinstance(key, bool) or int(key) != key or key < 0:
            raise ValueError(f"key must be a non-negative integer; got {key!r}")
        self.register_buffer("std", s)
        self.key = int(key)

    def forward(
        self,
        outputs: Tensor,
        *,
        indices: Sequence[int] | Tensor | None = None,
        seed: int = 0,
        stream: int = 0,
    ) -> Tensor:
        """``outputs [B, n_outputs]`` plus noise; image b is image ``indices[b]`` of the class."""
        if outputs.ndim != 2 or outputs.shape[1] != self.std.numel():
            raise ValueError(f"outputs must be [B, {self.std.numel()}]; got {tuple(outputs.shape)}")
        idx = batch_indices(indices, outputs.shape[0])
        noise = standard_normal(
            (self.std.numel(),), seed, stream, idx, tag=INTERNAL_NOISE_TAG, key=self.key
        )
        std = self.std.to(device=outputs.device, dtype=outputs.dtype)
        return outputs + std * to_device(noise, outputs.device, outputs.dtype)

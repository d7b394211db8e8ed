"""An anthropomorphic stereoscopic observer, as the paper's discussion proposes (Section 4).

"Stereo angles for humans generally lie between 6–10 degrees … The output data would be
filtered through pre-defined channels from existing literature that account for frequencies
most sensitive to the human visual system." This module supplies the three parts:

1. Channels tuned to human contrast sensitivity: the dense difference-of-Gaussians (D-DOG)
   channels of Abbey & Barrett (JOSA A 18:473, 2001), radially symmetric with frequency
   profiles

       C_j(ρ) = exp(−½ (ρ/(Q σ_j))²) − exp(−½ (ρ/σ_j)²),   σ_j = σ₀ αʲ,   j = 1 … n,

   ρ in cycles/pixel, with their parameters σ₀ = 0.005, α = 1.4, Q = 1.67, n = 10. The
   spatial channels are the exact inverse Fourier transforms (a Gaussian
   ``exp(−ρ²/(2s²))`` transforms to ``2πs²·exp(−2π²s²r²)``), sampled at pixel centres about
   the signal position, so no periodic wrap-around enters.
2. Stereo: the same channels applied to the left and right views (a stereo CHO), with the
   rig's stereo angle restricted to the human range 6–10° (:attr:`rig_options` gives the
   ``Rig`` keywords).
3. Internal noise, added to the channel covariance in proportion to its diagonal,

       K_int = ε · diag(K_v),       K_total = K_v + K_int,

   the "induced internal noise" model in which the internal noise of each channel is
   proportional to its variance due to the external (image) noise (Burgess & Colborne,
   JOSA A 5:617, 1988; used with D-DOG channels by Abbey & Barrett 2001). ε is a free
   parameter to be tuned against human data on images independent of the test set.
   :class:`InternalNoise` adds the same noise to channel outputs sample by sample,
   reproducibly per image, so that the empirical estimators and their exact intervals apply
   unchanged (the noise variance is then fixed from a given K_v).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchstereo.random import standard_normal

from ..display._checks import batch_indices
from .channelizer import Channelizer, hotelling_snr2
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
        return outputs + std * noise.to(device=outputs.device, dtype=outputs.dtype)


class AnthropomorphicStereoObserver:
    """Stereo CHO with D-DOG channels per view, a human stereo angle and internal noise.

    Args:
        stereo_angle: β in degrees, within the human range [6, 10] (Section 4).
        image_size: ``H`` or ``(H, W)`` of each view.
        n_channels, sigma0, alpha, q: D-DOG parameters (:func:`dense_dog_2d`).
        internal_noise: ε ≥ 0 of ``K_int = ε·diag(K_v)``; default 0 (no internal noise): set it
            from human data.
        center: signal position ``(y, x)`` in each view, pixel-index units (default: centre).

    Example:
        >>> import torch
        >>> from torchstereo.channels import AnthropomorphicStereoObserver
        >>> obs = AnthropomorphicStereoObserver(stereo_angle=8.0, image_size=32)
        >>> obs.rig_options()
        {'n_cameras': 2, 'beta': 8.0}
        >>> obs.channelizer(torch.randn(5, 2, 32, 32)).shape  # 10 D-DOG channels per eye
        torch.Size([5, 20])
    """

    def __init__(
        self,
        *,
        stereo_angle: float = 8.0,
        image_size: int | Sequence[int] = 32,
        n_channels: int = 10,
        sigma0: float = 0.005,
        alpha: float = 1.4,
        q: float = 1.67,
        internal_noise: float = 0.0,
        center: Sequence[float] | None = None,
    ) -> None:
        lo, hi = HUMAN_STEREO_ANGLES
        if not (math.isfinite(stereo_angle) and lo <= stereo_angle <= hi):
            raise ValueError(
                f"stereo_angle must lie in the human range [{lo:g}, {hi:g}] degrees; "
                f"got {stereo_angle}"
            )
        if not (math.isfinite(internal_noise) and internal_noise >= 0):
            raise ValueError(f"internal_noise must be ≥ 0; got {internal_noise}")
        self.stereo_angle = float(stereo_angle)
        self.internal_noise = float(internal_noise)
        self.image_size = _shape(image_size, 2, "image_size")
        self.channels = dense_dog_2d(
            self.image_size, n_channels=n_channels, sigma0=sigma0, alpha=alpha, q=q, center=center
        )
        self.channelizer = Channelizer(channels=self.channels)

    def rig_options(self) -> dict:
        """Keywords for ``torchstereo.render.Rig``: two cameras at the stereo angle."""
        return {"n_cameras": 2, "beta": self.stereo_angle}

    @property
    def p(self) -> int:
        """Number of channel outputs (both eyes): the p of the exact intervals."""
        return self.channelizer.n_outputs(2)

    def observer_covariance(self, channel_covariance: Tensor) -> Tensor:
        """``K_v + ε·diag(K_v)``: the covariance the observer's decision variable sees."""
        k = torch.as_tensor(channel_covariance, dtype=torch.float64)
        return k + internal_noise_covariance(k, self.internal_noise)

    def internal_noise_module(self, channel_covariance: Tensor, *, key: int = 0) -> InternalNoise:
        """Sample-level internal noise with variance ``ε·diag(K_v)`` per output."""
        k = torch.as_tensor(channel_covariance, dtype=torch.float64)
        var = torch.diagonal(internal_noise_covariance(k, self.internal_noise))
        return InternalNoise(std=var.clamp(min=0).sqrt(), key=key)

    def snr2(self, delta: Tensor, covariance: Tensor, *, rtol: float = 1e-4) -> float:
        """Analytic SNR² with internal noise for a known stereo signal ``delta [2, H, W]``."""
        if delta.ndim != 3 or delta.shape[0] != 2 or tuple(delta.shape[1:]) != self.image_size:
            raise ValueError(
                f"delta must be [2, {self.image_size[0]}, {self.image_size[1]}]; "
                f"got {tuple(delta.shape)}"
            )
        dv, kv = self.channelizer.moments(delta, covariance)
        return hotelling_snr2(dv, self.observer_covariance(kv), rtol=rtol)

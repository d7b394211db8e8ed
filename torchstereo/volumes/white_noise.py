"""Gaussian white-noise background (paper section 2.4: N(0, 1) per voxel)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchstereo._validate import as_real, as_size
from torchstereo.random import philox_normal_, volume_keys
from torchstereo.volumes._parallel import parallel_chunks
from torchstereo.volumes.base import Background

__all__ = ["RNGS", "WhiteNoise"]

#: The random streams a white-noise volume can be drawn from (:mod:`torchstereo.random`).
RNGS = ("mt19937", "philox")


class WhiteNoise(Background):
    """Gaussian white noise: every voxel iid ``N(mean, std²)``.

    The background of the paper's white-noise experiments (Zafar, Yesha & Badano 2014,
    section 2.4, ``N(0, 1)``): ``K = std² · I`` and mean ``mean``, the case whose Hotelling SNR
    is known in closed form (Ideal2D_T).

    Args:
        size: cube side or ``(D, H, W)``, voxels.
        mean: voxel mean, data units.
        std: voxel standard deviation, data units (> 0).
        rng: ``"mt19937"`` (default): each volume from its own MT19937 generator on the CPU,
            the streams of every published result; ``"philox"``: counter-based Philox4x32-10
            normals made on the volumes' device (:func:`torchstereo.random.philox_normal_`),
            so that on a GPU nothing is drawn on the host or copied from it. Other numbers,
            equally distributed; on the CPU several times slower than MT19937.

    Example:
        >>> noise = WhiteNoise(size=8)
        >>> noise.sample(range(4), seed=1).shape
        torch.Size([4, 8, 8, 8])
        >>> bool((noise.sample([2], seed=1) == noise.sample(range(4), seed=1)[2:3]).all())
        True
    """

    has_analytic_covariance = True

    def __init__(
        self,
        *,
        size: int | Sequence[int] = 32,
        mean: float = 0.0,
        std: float = 1.0,
        rng: str = "mt19937",
    ) -> None:
        super().__init__(as_size(size))
        self.mean = as_real("mean", mean)
        self.std = as_real("std", std, positive=True)
        if rng not in RNGS:
            raise ValueError(f"rng must be one of {RNGS}, got {rng!r}")
        self.rng = rng

    def _fill(self, index: torch.Tensor, seed: int, stream: int, out: torch.Tensor) -> torch.Tensor:
        if self.rng == "mt19937":
            return super()._fill(index, seed, stream, out)
        keys = volume_keys(seed, stream, index)
        philox_normal_(out.view(out.shape[0], -1), keys, self.mean, self.std)
        return out

    def _sample(self, generators: list[torch.Generator], out: torch.Tensor) -> torch.Tensor:
        on_cpu = out.device.type == "cpu"
        pinned = out.device.type == "cuda"  # page-locked staging only where CUDA copies from it
        host = out if on_cpu else torch.empty(out.shape, dtype=torch.float32, pin_memory=pinned)

        def fill(lo: int, hi: int) -> None:
            for b in range(lo, hi):
                host[b].normal_(self.mean, self.std, generator=generators[b])

        parallel_chunks(fill, len(generators))
        if not on_cpu:
            out.copy_(host, non_blocking=True)
        return out

    @property
    def white_variance(self) -> float:
        """``std²``: the voxels are iid, ``K = std²·I``."""
        return self.std**2

    def mean_value(self) -> float:
        """``mean``."""
        return self.mean

    def _covariance(self, voxels: torch.Tensor) -> torch.Tensor:
        same = voxels[:, None] == voxels[None, :]
        return same.to(torch.float64) * self.std**2

    def _config(self) -> dict:
        return {"size": self.shape, "mean": self.mean, "std": self.std, "rng": self.rng}

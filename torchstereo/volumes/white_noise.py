"""Gaussian white-noise background (paper section 2.4: N(0, 1) per voxel)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchstereo.volumes._checks import as_real, as_size
from torchstereo.volumes._parallel import parallel_chunks
from torchstereo.volumes.base import Background

__all__ = ["WhiteNoise"]


class WhiteNoise(Background):
    """Gaussian white noise: every voxel iid ``N(mean, std²)``.

    The background of the paper's white-noise experiments (Zafar, Yesha & Badano 2014,
    section 2.4, ``N(0, 1)``): ``K = std² · I`` and mean ``mean``, the case whose Hotelling SNR
    is known in closed form (Ideal2D_T).

    Args:
        size: cube side or ``(D, H, W)``, voxels.
        mean: voxel mean, data units.
        std: voxel standard deviation, data units (> 0).

    Example:
        >>> noise = WhiteNoise(size=8)
        >>> noise.sample(range(4), seed=1).shape
        torch.Size([4, 8, 8, 8])
        >>> bool((noise.sample([2], seed=1) == noise.sample(range(4), seed=1)[2:3]).all())
        True
    """

    has_analytic_covariance = True

    def __init__(
        self, *, size: int | Sequence[int] = 32, mean: float = 0.0, std: float = 1.0
    ) -> None:
        super().__init__(as_size(size))
        self.mean = as_real("mean", mean)
        self.std = as_real("std", std, positive=True)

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
        return {"size": self.shape, "mean": self.mean, "std": self.std}

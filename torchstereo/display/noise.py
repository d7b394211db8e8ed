"""Display noise: additive, luminance-dependent, reproducible per image.

A display adds temporal and spatial noise to the luminance it emits. :class:`DisplayNoise`
models it as independent Gaussian noise per pixel whose standard deviation grows with the
luminance,

    L′ = L + σ(L)·n,   σ(L) = sqrt(std² + (relative·L)²),   n ~ N(0, 1),

an absolute floor ``std`` and a constant coefficient of variation ``relative`` (the usual
description of measured display noise). Image i's noise depends only on
``(seed, stream, i, key)`` — its per-index generator of :mod:`torchstereo.random`, tagged
:data:`NOISE_TAG` — so the result does not change with batch size, order or the number of
processes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from torch import Tensor

from torchstereo._validate import IndexLike, batch_indices, check_images
from torchstereo.devices import to_device
from torchstereo.random import standard_normal

from .base import DisplayOperator

#: Constant that distinguishes display-noise draws from every other random stream.
NOISE_TAG = "display-noise"


class DisplayNoise(DisplayOperator):
    """Gaussian display noise ``σ(L) = sqrt(std² + (relative·L)²)`` per pixel.

    Random, not linear (no ``matrix``). With ``relative = 0`` it is additive white noise of
    variance ``std²``: an analytic observer can add ``std²·I`` to the covariance of its input
    instead (see :meth:`variance`).

    Args:
        std: absolute noise standard deviation, in the units of the input (data units, or
            cd/m² after a luminance operator); ≥ 0.
        relative: coefficient of variation (noise std per unit of |L|); ≥ 0.
        key: distinguishes two noise operators in one ``Compose`` (their draws are then
            independent); a non-negative integer.

    Example:
        >>> import torch
        >>> from torchstereo.display import DisplayNoise
        >>> t = DisplayNoise(std=0.5)
        >>> x = torch.zeros(3, 2, 8, 8)
        >>> a = t(x, indices=[0, 1, 2], seed=7)
        >>> bool(torch.equal(a[1:], t(x[1:], indices=[1, 2], seed=7)))
        True
    """

    is_random = True

    def __init__(self, *, std: float = 0.0, relative: float = 0.0, key: int = 0) -> None:
        super().__init__()
        if not (math.isfinite(std) and std >= 0.0):
            raise ValueError(f"std must be a finite number ≥ 0; got {std}")
        if not (math.isfinite(relative) and relative >= 0.0):
            raise ValueError(f"relative must be a finite number ≥ 0; got {relative}")
        if isinstance(key, bool) or int(key) != key or key < 0:
            raise ValueError(f"key must be a non-negative integer; got {key!r}")
        self.std, self.relative, self.key = float(std), float(relative), int(key)

    def variance(self, images: Tensor) -> Tensor:
        """Per-pixel noise variance ``σ(L)² = std² + relative²·L²`` (same shape as ``images``)."""
        return self.std**2 + (self.relative * images) ** 2

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        """Add noise to ``images[B, views, H, W]``; image b is image ``indices[b]`` of the class.

        ``indices`` defaults to ``0 … B − 1``; pass the images' global indices whenever a run
        is split into batches, or every batch would get the same noise.
        """
        b, v, h, w = check_images(images)
        idx = batch_indices(indices, b)
        noise = standard_normal((v, h, w), seed, stream, idx, tag=NOISE_TAG, key=self.key)
        noise = to_device(noise, images.device, images.dtype)
        return images + self.variance(images).sqrt() * noise

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        raise ValueError(
            "DisplayNoise is random and has no matrix; for additive noise (relative=0) add "
            "std²·I to the covariance of an analytic observer instead"
        )

    def extra_repr(self) -> str:
        return f"std={self.std}, relative={self.relative}, key={self.key}"

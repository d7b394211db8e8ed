"""Shape checks and index handling shared by the display operators.

A random quantity attached to image ``i`` depends only on ``(seed, stream, i)`` and on a
constant naming what is drawn, never on the batch it was drawn in: its numbers come from the
per-index generators of :mod:`torchstereo.random`, so batch size, ordering and the number of
processes cannot change a result.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torchstereo.random import as_indices

IndexLike = Tensor | Sequence[int] | range | None


def check_images(images: Tensor, *, name: str = "images") -> tuple[int, int, int, int]:
    """Check that ``images`` is a floating ``Tensor[B, views, H, W]``; return its shape."""
    if not isinstance(images, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (B, views, H, W)")
    if images.ndim != 4:
        raise ValueError(
            f"{name} must have shape (B, views, H, W) (4 dimensions); got shape "
            f"{tuple(images.shape)}"
        )
    if not images.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor; got dtype {images.dtype}")
    b, v, h, w = images.shape
    return int(b), int(v), int(h), int(w)


def check_image_shape(image_shape: Sequence[int], *, name: str = "image_shape") -> tuple:
    """Check a ``(views, H, W)`` tuple of positive ints and return it as a tuple."""
    shape = tuple(int(s) for s in image_shape)
    if len(shape) != 3 or any(s < 1 for s in shape):
        raise ValueError(f"{name} must be (views, H, W) with positive entries; got {image_shape}")
    return shape


def batch_indices(indices: IndexLike, batch: int) -> Tensor:
    """Image indices of a batch as a 1-D int64 CPU tensor of length ``batch``.

    ``None`` means the batch holds images ``0 … batch − 1``.
    """
    if indices is None:
        return torch.arange(batch, dtype=torch.int64)
    idx = as_indices(indices)
    if idx.numel() != batch:
        raise ValueError(f"indices must have one entry per image: got {idx.numel()}, batch {batch}")
    return idx

"""Shape checks, index handling and per-image seeding shared by the display operators.

Reproducibility (DESIGN.md): a random quantity attached to image ``i`` depends only on
``(seed, stream, i)`` and on a constant naming what is drawn, never on the batch it was drawn
in. :func:`image_generator` builds the per-image ``torch.Generator`` from a hash of those
values, so batch size, ordering and the number of processes cannot change a result.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import torch
from torch import Tensor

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
    idx = torch.as_tensor(list(indices) if isinstance(indices, range) else indices)
    if idx.numel() == 0:
        idx = idx.reshape(0).to(torch.int64)
    if idx.ndim != 1 or idx.is_floating_point() or idx.is_complex() or idx.dtype == torch.bool:
        raise ValueError(
            f"indices must be a 1-D sequence of non-negative integers; got dtype {idx.dtype} "
            f"and shape {tuple(idx.shape)}"
        )
    if idx.numel() != batch:
        raise ValueError(f"indices must have one entry per image: got {idx.numel()}, batch {batch}")
    idx = idx.to(device="cpu", dtype=torch.int64)
    if idx.numel() and int(idx.min()) < 0:
        raise ValueError(f"indices must be non-negative; got minimum {int(idx.min())}")
    return idx


def check_seed_stream(seed: int, stream: int) -> tuple[int, int]:
    """Validate ``seed`` and ``stream`` (non-negative integers)."""
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")
    if isinstance(stream, bool) or int(stream) != stream or stream < 0:
        raise ValueError(f"stream must be a non-negative integer; got {stream!r}")
    return int(seed), int(stream)


def image_seed(tag: str, seed: int, stream: int, index: int, key: int = 0) -> int:
    """63-bit seed for image ``index``: a BLAKE2b hash of ``(tag, key, seed, stream, index)``."""
    text = f"torchstereo/{tag}/{key}/{seed}/{stream}/{index}".encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little") >> 1


def image_generator(tag: str, seed: int, stream: int, index: int, key: int = 0) -> torch.Generator:
    """A CPU ``torch.Generator`` seeded for one image (see :func:`image_seed`)."""
    gen = torch.Generator(device="cpu")
    gen.manual_seed(image_seed(tag, seed, stream, index, key))
    return gen


def per_image_normal(
    tag: str, shape: Sequence[int], indices: Tensor, seed: int, stream: int, key: int = 0
) -> Tensor:
    """Standard normal float32 draws ``Tensor[len(indices), *shape]``, one generator per image.

    Drawn on the CPU so that the numbers do not depend on the device they are used on.
    """
    out = torch.empty((len(indices), *shape), dtype=torch.float32)
    for row, i in enumerate(indices.tolist()):
        torch.randn(
            tuple(shape), generator=image_generator(tag, seed, stream, i, key), out=out[row]
        )
    return out

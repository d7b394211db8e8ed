"""The boundary checks every stage shares: sizes, real parameters, voxel indices, image shapes
and per-image indices.

Every check raises ``ValueError`` naming the parameter and the allowed range before any work is
done, so that a bad configuration fails at construction and not deep inside a batch. A random
quantity attached to image ``i`` depends only on ``(seed, stream, i)`` (the index and seed
checks belong to :mod:`torchstereo.random`, which every stage shares).
"""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Sequence

import torch
from torch import Tensor

from torchstereo.random import UINT64_LIMIT, as_indices, as_uint64

__all__ = [
    "UINT64_LIMIT",
    "IndexLike",
    "as_center",
    "as_indices",
    "as_int",
    "as_real",
    "as_size",
    "as_uint64",
    "as_voxels",
    "batch_indices",
    "check_image_shape",
    "check_images",
]


def as_int(value: object) -> int | None:
    """``value`` as a Python int if it is an integer (int, NumPy or one-element torch integer),
    else ``None``. Booleans are not integers here."""
    if isinstance(value, bool) or (
        isinstance(value, torch.Tensor) and (value.is_floating_point() or value.dtype == torch.bool)
    ):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def as_size(size: int | Sequence[int], *, ndim: int = 3, name: str = "size") -> tuple[int, ...]:
    """``size`` as a tuple of ``ndim`` positive ints: an int means a cube (square for 2D).

    The one parser of volume (and image) sizes: backgrounds, signals, the rig of S, stored
    volumes and the configuration all read ``int | (D, H, W)`` here.
    """
    axes = {3: "a (D, H, W) tuple", 2: "an (H, W) tuple"}.get(ndim, f"a {ndim}-tuple")
    message = f"{name} must be a positive int or {axes} of ints, got {size!r}"
    n = as_int(size)
    if n is not None:
        dims = (n,) * ndim
    elif isinstance(size, (str, bytes)):
        raise ValueError(message)
    else:
        try:
            parts = tuple(as_int(s) for s in size)
        except TypeError:
            raise ValueError(message) from None
        if len(parts) != ndim or any(s is None for s in parts):
            raise ValueError(message)
        dims = parts
    if any(s < 1 for s in dims):
        raise ValueError(f"{name} must be positive (>= 1 voxel per axis), got {size!r}")
    return dims


def as_real(
    name: str,
    value: float,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    below: float | None = None,
) -> float:
    """``value`` as a finite float; optionally > 0, >= 0 and/or < ``below``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonnegative and not value >= 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    if below is not None and not value < below:
        raise ValueError(f"{name} must be < {below}, got {value!r}")
    return value


def as_center(
    center: Sequence[float] | None, dims: tuple[int, ...], *, name: str = "center"
) -> tuple[float, ...]:
    """A signal centre in voxel-index units, one finite coordinate per axis; ``None``: the middle.

    Index units: voxel ``k`` along an axis of ``n`` voxels has its centre at ``k``, so the cube
    centre is ``(n - 1) / 2``, which lies between two voxels when ``n`` is even.
    """
    if center is None:
        return tuple((n - 1) / 2 for n in dims)
    if isinstance(center, (str, bytes)) or not isinstance(center, Sequence | torch.Tensor):
        raise ValueError(f"{name} must be None or {len(dims)} coordinates, got {center!r}")
    if len(center) != len(dims):
        raise ValueError(f"{name} must have {len(dims)} coordinates (one per axis), got {center!r}")
    return tuple(as_real(f"{name}[{k}]", float(c)) for k, c in enumerate(center))


def as_voxels(voxels, shape: tuple[int, int, int], *, name: str = "voxels") -> torch.Tensor:
    """Flat voxel indices (raveled (z, y, x) order) as a CPU int64 tensor, range-checked."""
    tensor = as_indices(voxels, name=name)
    numel = shape[0] * shape[1] * shape[2]
    if tensor.numel() and int(tensor.max()) >= numel:
        raise ValueError(
            f"{name} must be flat indices in [0, {numel}) for a volume of shape {shape}, "
            f"got maximum {int(tensor.max())}"
        )
    return tensor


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

"""Voxel geometry shared by backgrounds and signals (docs/design.md, Geometry conventions).

The cube is centred on the origin and voxels are unit cubes: voxel ``(k, j, i)`` of a
``(D, H, W)`` volume has its centre at ``(z, y, x) = (k + 0.5 - D/2, j + 0.5 - H/2,
i + 0.5 - W/2)``. Coordinates here are always listed in array order ``(z, y, x)``.
"""

from __future__ import annotations

import torch


def axis_centres(n: int, *, dtype=torch.float64, device=None) -> torch.Tensor:
    """Centres of the ``n`` voxels along one axis: ``k + 0.5 - n/2``, shape ``(n,)``."""
    return torch.arange(n, dtype=dtype, device=device) + (0.5 - n / 2)


def voxel_centres(
    voxels: torch.Tensor, shape: tuple[int, int, int], *, dtype=torch.float64
) -> torch.Tensor:
    """Centres ``(z, y, x)`` of the voxels with flat (raveled) indices ``voxels``: ``(n, 3)``."""
    depth, height, width = shape
    k = torch.div(voxels, height * width, rounding_mode="floor")
    rest = voxels - k * height * width
    j = torch.div(rest, width, rounding_mode="floor")
    i = rest - j * width
    index = torch.stack((k, j, i), dim=-1).to(dtype)
    return index + torch.tensor([0.5 - depth / 2, 0.5 - height / 2, 0.5 - width / 2], dtype=dtype)


def cube_bounds(shape: tuple[int, ...], padding: float = 0.0) -> torch.Tensor:
    """``(lo, hi)`` per axis of the cube grown by ``padding`` voxels per side: ``(ndim, 2)``."""
    half = torch.tensor([n / 2 for n in shape], dtype=torch.float64)
    return torch.stack((-half - padding, half + padding), dim=-1)


def centre_bounds(shape: tuple[int, ...], reach: float = 0.0) -> torch.Tensor:
    """``(lo, hi)`` per axis of the box of voxel centres grown by ``reach``: ``(ndim, 2)``."""
    half = torch.tensor([n / 2 - 0.5 for n in shape], dtype=torch.float64)
    return torch.stack((-half - reach, half + reach), dim=-1)

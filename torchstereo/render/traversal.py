"""Exact ray–voxel traversal: "voxels as boxes" (Section 2.1).

The exact reference of a ray is the ordered list of voxels its segment through the cube
intersects, each with the length of the chord it cuts, as found by the 3D DDA of Amanatides &
Woo (Eurographics 1987). Two implementations:

- :func:`traverse`, vectorised over rays: every crossing time of the ray with an interior voxel
  plane, t = (b − p_a)/d_a, sorted between the entry and exit times; each interval between two
  consecutive crossings lies in one voxel (the one containing its midpoint). This visits the
  same voxels in the same order as the stepping algorithm, without a loop. Only the planes
  between the segment's end coordinates (with a margin) are tried: the same times as trying
  them all, and faster (docs/RESULTS.md, "Measurements behind the code's choices").
- :func:`torchstereo.testing.traverse_reference`, one ray at a time in plain Python, the
  stepping algorithm itself; slow and obviously correct, for tests.

Conventions: world coordinates (x, y, z) with the cube ``(D, H, W)`` centred on the origin;
voxel (k, j, i) is the half-open box [i, i + 1) × [j, j + 1) × [k, k + 1) in voxel coordinates
p = world + (W/2, H/2, D/2), so a ray lying exactly on a shared face belongs to the voxel on its
positive side. Flat voxel index = k·H·W + j·W + i (raveled (z, y, x)). Intervals shorter than
``eps`` (a ray through an edge or corner) are dropped.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

#: Chords shorter than this (in voxels) are edge/corner grazes and are not counted as hits.
CHORD_EPS = 1e-9

# Rays per vectorised chunk are chosen so that the crossing-time table stays below this size.
_MAX_TABLE = 1 << 22


def _check_rays(origins: Tensor, directions: Tensor, shape: tuple[int, int, int]) -> None:
    if origins.ndim != 2 or origins.shape[-1] != 3 or directions.shape != origins.shape:
        raise ValueError(
            "origins and directions must both have shape (R, 3), got "
            f"{tuple(origins.shape)} and {tuple(directions.shape)}"
        )
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"shape must be a positive (D, H, W), got {shape!r}")


def ray_box(
    origins: Tensor, directions: Tensor, shape: tuple[int, int, int]
) -> tuple[Tensor, Tensor, Tensor]:
    """Slab test: entry and exit parameters of each ray in the cube ``shape`` = (D, H, W).

    Args:
        origins, directions: float64 ``(R, 3)`` world (x, y, z).

    Returns:
        ``(t_enter, t_exit, hit)``: float64 ``(R,)``, float64 ``(R,)``, bool ``(R,)``. The chord
        length is (t_exit − t_enter)·|d| where ``hit``.
    """
    _check_rays(origins, directions, shape)
    d, h, w = shape
    extent = torch.tensor([w, h, d], dtype=torch.float64, device=origins.device)
    p = origins.to(torch.float64) + extent / 2.0
    dirs = directions.to(torch.float64)
    moving = dirs != 0
    safe = torch.where(moving, dirs, torch.ones_like(dirs))
    t_a = (0.0 - p) / safe
    t_b = (extent - p) / safe
    inside = (p >= 0) & (p < extent)
    inf = torch.full_like(p, math.inf)
    lo = torch.where(moving, torch.minimum(t_a, t_b), torch.where(inside, -inf, inf))
    hi = torch.where(moving, torch.maximum(t_a, t_b), torch.where(inside, inf, -inf))
    t_enter = lo.amax(dim=-1)
    t_exit = hi.amin(dim=-1)
    hit = t_exit - t_enter > CHORD_EPS
    return t_enter, t_exit, hit


def _plane_window(
    p: Tensor, directions: Tensor, t_in: Tensor, t_out: Tensor, hit: Tensor, axis: int, n: int
) -> Tensor:
    """float64 ``(R, K)``: for each ray, K consecutive interior planes of ``axis`` (1 … n − 1,
    larger values past it) that include every plane its segment crosses, K the most any ray
    needs. The planes crossed lie between the segment's end coordinates; one plane of margin on
    each side covers their rounding. ``t_in``, ``t_out``: entry and exit times, 0 where the ray
    misses."""
    a = p[:, axis] + t_in * directions[:, axis]
    b = p[:, axis] + t_out * directions[:, axis]
    first = (torch.floor(torch.minimum(a, b)) - 1.0).clamp(1.0, n - 1.0)
    last = (torch.ceil(torch.maximum(a, b)) + 1.0).clamp(1.0, n - 1.0)
    span = torch.where(hit, last - first + 1.0, torch.zeros_like(first))
    width = int(span.max()) if span.numel() else 0
    return first[:, None] + torch.arange(width, dtype=torch.float64, device=p.device)[None, :]


def _traverse_chunk(
    origins: Tensor,
    directions: Tensor,
    shape: tuple[int, int, int],
    eps: float,
    *,
    windowed: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """One chunk of :func:`traverse`. ``windowed=False`` tries every interior plane of every
    axis (the plain form); the default tries only each ray's window of planes
    (:func:`_plane_window`): the same crossing times, so the same result bit for bit, from a
    table about half as wide for rays that cross the cube obliquely."""
    d, h, w = shape
    extent = torch.tensor([w, h, d], dtype=torch.float64, device=origins.device)
    p = origins + extent / 2.0
    t_enter, t_exit, hit = ray_box(origins, directions, shape)
    zero = torch.zeros_like(t_enter)
    t_in, t_out = torch.where(hit, t_enter, zero), torch.where(hit, t_exit, zero)
    times = [t_in[:, None], t_out[:, None]]
    for axis, n in enumerate((w, h, d)):
        if n < 2:
            continue
        if windowed:
            planes = _plane_window(p, directions, t_in, t_out, hit, axis, n)
        else:
            planes = torch.arange(1, n, dtype=torch.float64, device=origins.device)[None, :]
        da = directions[:, axis : axis + 1]
        t = (planes - p[:, axis : axis + 1]) / torch.where(da != 0, da, torch.ones_like(da))
        keep = (da != 0) & (t > t_enter[:, None]) & (t < t_exit[:, None]) & hit[:, None]
        if windowed:
            keep &= planes <= n - 1
        times.append(torch.where(keep, t, torch.full_like(t, math.inf)))
    # Sorted, each row runs t_enter, interior crossings…, t_exit, then +inf padding.
    times, _ = torch.sort(torch.cat(times, dim=1), dim=1)
    start, end = times[:, :-1], times[:, 1:]
    seg = torch.where(torch.isfinite(end), end - start, torch.zeros_like(end))
    speed = torch.linalg.vector_norm(directions, dim=-1, keepdim=True)
    length = seg * speed
    valid = (length > eps) & hit[:, None]
    mid = torch.where(valid, 0.5 * (start + end), torch.zeros_like(start))
    point = p[:, None, :] + mid[..., None] * directions[:, None, :]
    cell = torch.floor(point).long()
    upper = torch.tensor([w - 1, h - 1, d - 1], device=origins.device)
    cell = torch.minimum(cell.clamp_min(0), upper)
    flat = (cell[..., 2] * h + cell[..., 1]) * w + cell[..., 0]
    # Compact the valid intervals to the front of each row, keeping their order.
    order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)
    valid = torch.gather(valid, 1, order)
    flat = torch.where(valid, torch.gather(flat, 1, order), torch.full_like(flat, -1))
    length = torch.where(valid, torch.gather(length, 1, order), torch.zeros_like(length))
    return flat, length, valid.sum(dim=1)


def traverse(
    origins: Tensor,
    directions: Tensor,
    shape: tuple[int, int, int],
    *,
    eps: float = CHORD_EPS,
) -> tuple[Tensor, Tensor, Tensor]:
    """Ordered voxels and chord lengths of each ray through the cube (vectorised DDA).

    Args:
        origins: float64 ``(R, 3)`` world (x, y, z) points on the rays.
        directions: float64 ``(R, 3)`` directions; t grows front to back. Chord lengths are in
            voxels for any non-zero direction length.
        shape: the volume ``(D, H, W)``.
        eps: shortest chord counted as a hit.

    Returns:
        ``(index, length, count)``: int64 ``(R, L)`` flat voxel indices in order along the ray
        (−1 past ``count``), float64 ``(R, L)`` chord lengths (0 past ``count``), int64 ``(R,)``
        the number of voxels hit; L = max(count, 1).
    """
    _check_rays(origins, directions, shape)
    origins = origins.to(torch.float64)
    directions = directions.to(torch.float64)
    n_times = 2 + sum(max(n - 1, 0) for n in shape)
    step = max(1, _MAX_TABLE // n_times)
    parts = [
        _traverse_chunk(origins[s : s + step], directions[s : s + step], shape, eps)
        for s in range(0, origins.shape[0], step)
    ]
    if not parts:
        empty = torch.empty(0, 1, dtype=torch.long)
        return empty, empty.to(torch.float64), torch.empty(0, dtype=torch.long)
    width = max(1, max(int(c.max()) if c.numel() else 0 for _, _, c in parts))

    def fit(t: Tensor, value: float) -> Tensor:  # chunks' tables differ in width
        t = t[:, :width]
        return torch.nn.functional.pad(t, (0, width - t.shape[1]), value=value)

    index = torch.cat([fit(f, -1) for f, _, _ in parts])
    length = torch.cat([fit(ell, 0.0) for _, ell, _ in parts])
    count = torch.cat([c for _, _, c in parts])
    return index, length, count

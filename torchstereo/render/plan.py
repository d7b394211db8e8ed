"""Ray plans: what every pixel's ray reads, computed once per rig and shared by all volumes.

A :class:`RayPlan` lists, for each ray r and each sample l along it (front to back), ``T`` taps
``(index, weight)`` into a flat source array, plus the path length that sample stands for:

- ``interpolation="exact"``: samples are the voxels the ray's segment intersects, in order
  (Amanatides–Woo, :mod:`torchstereo.render.traversal`), one tap of weight 1, length = chord;
- ``"nearest"`` / ``"trilinear"``: samples at ``k = samples_per_voxel`` per unit length along the
  ray (:func:`sample_parameters`), taps = the voxel containing the point, or the 8 (fewer in
  thin dimensions) trilinear neighbours with border clamping, length = 1/k. Samples outside the
  cube are dropped, so they never contribute.

Structure it exploits. With orthographic rays and a rotation that leaves y alone (Ω4 = y, the
paper's case) image row j reads only volume y-row(s) at height v_j: the plan is then one (z, x)
table for all rows (``mode="rows"``, source = the D·W plane), plus a per-row selection (exact,
nearest) or linear weights (trilinear) along y. Otherwise the plan is over whole rays in the
cube (``mode="volume"``, source = D·H·W). Cameras with identical rotations (β = 0) share one
plan: ``camera_map`` sends each camera to its unique view.

Padding: samples past ``count[r]`` repeat sample 0's taps (harmless for max/min) and have
length 0; rays with ``count = 0`` miss the cube.

Slabs (:class:`SlabPlan`, exact MIP/MinIP of a ``rows`` plan). A ray of the (z, x) plane at
most 45° from z (|tan θ| ≤ 1: |β/2| ≤ 45° about y) advances at most one voxel along x per
z-slab [k, k + 1), so it meets one voxel or two x-neighbours in each. The extremum of
Eq. (14) over the voxels it meets is then the extremum, over the slabs it crosses, of one entry
of a table holding every voxel and the pairwise extremum of every pair of x-neighbours: at
most D taps per ray instead of one per voxel, with the same result (max and min are exact).
:func:`build_slab_plan` reads the slabs off the exact plan itself, so it visits exactly the
voxels the traversal visits (grazed edges and corners excluded alike), and declines (returns
None) where some slab holds more voxels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchstereo.render.rig import Rig
from torchstereo.render.traversal import ray_box, traverse

INTERPOLATIONS = ("exact", "nearest", "trilinear")


@dataclass
class RayPlan:
    """Padded per-ray taps. Shapes: R rays, L samples per ray, T taps per sample.

    Attributes:
        mode: ``"rows"`` (R = U·W′ rays of the (z, x) plane, source D·W) or ``"volume"``
            (R = U·H′·W′, source D·H·W), U = number of unique views.
        index: int64 ``(R, L, T)`` flat source indices ((z, x) or (z, y, x) raveled).
        weight: float64 ``(R, L, T)`` interpolation weights.
        length: float64 ``(R, L)`` path length per sample (0 past ``count``).
        count: int64 ``(R,)`` samples inside the cube.
        camera_map: int64 ``(n_cameras,)`` unique view of each camera.
        row_index, row_weight: ``mode="rows"`` only: int64 / float64 ``(H′, Ty)`` y-rows read
            by image row j, and their weights.
        row_valid: bool ``(H′,)``: image rows whose rays pass through the cube.
        volume_shape, image_shape: ``(D, H, W)`` and ``(H′, W′)``.
    """

    mode: str
    index: Tensor
    weight: Tensor
    length: Tensor
    count: Tensor
    camera_map: Tensor
    row_index: Tensor | None
    row_weight: Tensor | None
    row_valid: Tensor | None
    volume_shape: tuple[int, int, int]
    image_shape: tuple[int, int]

    @property
    def n_views(self) -> int:
        return int(self.camera_map.max()) + 1

    def pixel_valid(self) -> Tensor:
        """bool ``(views, H′, W′)``: pixels whose ray reads at least one sample."""
        hp, wp = self.image_shape
        if self.mode == "rows":
            cols = (self.count > 0).view(self.n_views, 1, wp)
            return cols & self.row_valid.view(1, hp, 1)
        return (self.count > 0).view(-1, hp, wp)


def unique_rotations(rig: Rig) -> tuple[Tensor, Tensor]:
    """Distinct camera rotations and the map camera → distinct index (β = 0 renders once).

    Returns float64 ``(U, 3, 3)`` and int64 ``(n_cameras,)``.
    """
    rot = rig.rotations
    unique: list[Tensor] = []
    mapping = []
    for r in rot:
        for u, q in enumerate(unique):
            if torch.equal(q, r):
                mapping.append(u)
                break
        else:
            mapping.append(len(unique))
            unique.append(r)
    return torch.stack(unique), torch.tensor(mapping, dtype=torch.long)


def _rays(rig: Rig, rotations: Tensor, rows: bool) -> tuple[Tensor, Tensor]:
    """World rays ``(U, H′, W′, 3)`` for the given rotations; for ``rows`` only image row 0,
    with y set to 0 (the rays of the (z, x) plane, ``(U, 1, W′, 3)``)."""
    o_cam, w_cam = rig.camera_origins(), rig.camera_directions()
    if rows:
        o_cam, w_cam = o_cam[:1].clone(), w_cam[:1].clone()
        o_cam[..., 1] = 0.0
    origins = torch.einsum("cab,hwb->chwa", rotations, o_cam)
    directions = torch.einsum("cab,hwb->chwa", rotations, w_cam)
    directions = torch.where(directions.abs() < 1e-15, torch.zeros_like(directions), directions)
    return origins, directions


def sample_parameters(rig: Rig, samples_per_voxel: int) -> Tensor:
    """Ray parameters t_s of the sampled renderers, float64 ``(S,)``, front to back.

    t_s = t_a + (s + 0.5)/k for every integer s whose sample can fall inside the cube, with the
    anchor t_a = −D/2 (orthographic: t from the image plane, so that at β = 0 and k = 1 the
    samples are the voxel centres) or distance − D/2 (perspective: t from the eye). The same t
    grid serves every ray of every camera; samples outside the cube are masked.
    """
    k = samples_per_voxel
    depth = rig.volume_shape[0]
    anchor = -depth / 2.0 if rig.projection == "orthographic" else rig.distance - depth / 2.0
    origins, directions = rig.rays()
    t_enter, t_exit, hit = ray_box(
        origins.reshape(-1, 3), directions.reshape(-1, 3), rig.volume_shape
    )
    if not bool(hit.any()):
        return torch.tensor([anchor + 0.5 / k], dtype=torch.float64)
    t_min, t_max = float(t_enter[hit].min()), float(t_exit[hit].max())
    s_lo = math.ceil((t_min - anchor) * k - 0.5 - 1e-9)
    s_hi = math.floor((t_max - anchor) * k - 0.5 + 1e-9)
    s = torch.arange(s_lo, max(s_hi, s_lo) + 1, dtype=torch.float64)
    return anchor + (s + 0.5) / k


def voxel_coordinates(points: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """World (x, y, z) → voxel coordinates p = world + (W/2, H/2, D/2); the cube is [0, n)."""
    d, h, w = shape
    return points + torch.tensor([w / 2.0, h / 2.0, d / 2.0], dtype=points.dtype)


def inside(p: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """bool: voxel-coordinate points inside the half-open cube [0, W) × [0, H) × [0, D)."""
    d, h, w = shape
    extent = torch.tensor([w, h, d], dtype=p.dtype)
    return ((p >= 0) & (p < extent)).all(dim=-1)


def _linear_taps_1d(c: Tensor, n: int) -> tuple[Tensor, Tensor]:
    """Linear interpolation taps along one axis with border clamping (as ``grid_sample``'s
    ``padding_mode="border"``): voxel-coordinate c, voxel centres at i + 0.5."""
    if n == 1:
        return torch.zeros(*c.shape, 1, dtype=torch.long), torch.ones(*c.shape, 1, dtype=c.dtype)
    x = (c - 0.5).clamp(0.0, n - 1.0)
    i0 = torch.floor(x).long().clamp(0, n - 1)
    f = x - i0.to(x.dtype)
    i1 = (i0 + 1).clamp_max(n - 1)
    return torch.stack([i0, i1], dim=-1), torch.stack([1.0 - f, f], dim=-1)


def interpolation_taps(
    p: Tensor, shape: tuple[int, int, int], interpolation: str
) -> tuple[Tensor, Tensor]:
    """Taps of points p (voxel coordinates, ``(..., 3)``) into the flat ``(D, H, W)`` volume.

    ``"exact"``/``"nearest"``: the voxel containing the point (floor), weight 1.
    ``"trilinear"``: the products of the 1D linear taps along z, y, x (z-major order).
    Returns int64 ``(..., T)`` and float64 ``(..., T)``.
    """
    d, h, w = shape
    if interpolation in ("exact", "nearest"):
        upper = torch.tensor([w - 1, h - 1, d - 1])
        cell = torch.minimum(torch.floor(p).long().clamp_min(0), upper)
        flat = (cell[..., 2] * h + cell[..., 1]) * w + cell[..., 0]
        return flat[..., None], torch.ones_like(p[..., :1])
    iz, wz = _linear_taps_1d(p[..., 2], d)
    iy, wy = _linear_taps_1d(p[..., 1], h)
    ix, wx = _linear_taps_1d(p[..., 0], w)
    flat = (iz[..., :, None, None] * h + iy[..., None, :, None]) * w + ix[..., None, None, :]
    weight = wz[..., :, None, None] * wy[..., None, :, None] * wx[..., None, None, :]
    return flat.flatten(-3), weight.flatten(-3)


def _compact(
    valid: Tensor, index: Tensor, weight: Tensor, length: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Move each ray's valid samples to the front (order kept), trim to the longest ray, and
    pad with copies of sample 0 (length 0). Shapes ``(R, S)``, ``(R, S, T)``, ``(R, S, T)``,
    ``(R, S)``."""
    order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)
    count = valid.sum(dim=1)
    width = max(1, int(count.max()) if count.numel() else 1)
    order = order[:, :width]
    taps = index.shape[-1]
    index = torch.gather(index, 1, order[..., None].expand(-1, -1, taps))
    weight = torch.gather(weight, 1, order[..., None].expand(-1, -1, taps))
    length = torch.gather(length, 1, order)
    return _pad_with_first(index, weight, length, count)


def _pad_with_first(
    index: Tensor, weight: Tensor, length: Tensor, count: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    width = index.shape[1]
    live = torch.arange(width)[None, :] < count[:, None]
    hit = (count > 0)[:, None, None]
    first_index = torch.where(hit, index[:, :1], torch.zeros_like(index[:, :1]))
    first_weight = torch.where(hit, weight[:, :1], torch.zeros_like(weight[:, :1]))
    index = torch.where(live[..., None], index, first_index)
    weight = torch.where(live[..., None], weight, first_weight)
    length = torch.where(live, length, torch.zeros_like(length))
    return index.contiguous(), weight.contiguous(), length.contiguous(), count


def _row_taps(rig: Rig, interpolation: str) -> tuple[Tensor, Tensor, Tensor]:
    """y-rows read by each image row (``mode="rows"``): ``(H′, Ty)`` indices and weights, and
    whether the row's height v_j is inside the cube."""
    h = rig.volume_shape[1]
    _, v = rig.pixel_coordinates()
    y = v[:, 0] + h / 2.0
    valid = (y >= 0) & (y < h)
    if interpolation == "trilinear":
        index, weight = _linear_taps_1d(y, h)
    else:
        index = torch.floor(y).long().clamp(0, h - 1)[:, None]
        weight = torch.ones(y.shape[0], 1, dtype=torch.float64)
    return index, weight, valid


def build_plan(rig: Rig, *, interpolation: str = "exact", samples_per_voxel: int = 1) -> RayPlan:
    """The ray plan of ``rig`` for one interpolation (see the module docstring)."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    rotations, camera_map = unique_rotations(rig)
    rows = rig.rows_separable
    d, h, w = rig.volume_shape
    shape = (d, 1, w) if rows else (d, h, w)
    origins, directions = _rays(rig, rotations, rows)
    origins, directions = origins.reshape(-1, 3), directions.reshape(-1, 3)
    if interpolation == "exact":
        index, length, count = traverse(origins, directions, shape)
        index = index.clamp_min(0)[..., None]
        weight = torch.ones_like(length)[..., None]
        index, weight, length, count = _pad_with_first(index, weight, length, count)
    else:
        t = sample_parameters(rig, samples_per_voxel)
        points = origins[:, None, :] + t[None, :, None] * directions[:, None, :]
        p = voxel_coordinates(points, shape)
        valid = inside(p, shape)
        index, weight = interpolation_taps(p, shape, interpolation)
        length = torch.full(valid.shape, 1.0 / samples_per_voxel, dtype=torch.float64)
        index, weight, length, count = _compact(valid, index, weight, length)
    if rows:
        row_index, row_weight, row_valid = _row_taps(rig, interpolation)
    else:
        row_index = row_weight = row_valid = None
    return RayPlan(
        mode="rows" if rows else "volume",
        index=index,
        weight=weight,
        length=length,
        count=count,
        camera_map=camera_map,
        row_index=row_index,
        row_weight=row_weight,
        row_valid=row_valid,
        volume_shape=rig.volume_shape,
        image_shape=rig.image_shape,
    )


def build_depth_plan(rig: Rig, depth_indices: Tensor, *, interpolation: str = "exact") -> RayPlan:
    """Plan that reads one point per pixel per depth: slice k of each camera is the plane at
    camera depth z_k = k + 0.5 − D/2 (``slice`` and ``volume`` methods; at β = 0 and Ω1 = 1 it
    is the volume's slice k). ``mode="volume"``, R = U·K·H′·W′ rays of one sample each."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    rotations, camera_map = unique_rotations(rig)
    shape = rig.volume_shape
    depths = depth_indices.to(torch.float64) + 0.5 - shape[0] / 2.0
    points = torch.einsum("uab,khwb->ukhwa", rotations, rig.camera_depth_points(depths))
    points = points.reshape(-1, 1, 3)
    p = voxel_coordinates(points, shape)
    valid = inside(p, shape)
    index, weight = interpolation_taps(p, shape, interpolation)
    length = torch.ones(valid.shape, dtype=torch.float64)
    index, weight, length, count = _pad_with_first(index, weight, length, valid.sum(dim=1))
    return RayPlan(
        mode="volume",
        index=index,
        weight=weight,
        length=length,
        count=count,
        camera_map=camera_map,
        row_index=None,
        row_weight=None,
        row_valid=None,
        volume_shape=shape,
        image_shape=rig.image_shape,
    )


@dataclass
class SlabPlan:
    """One tap per z-slab for each ray of an exact ``rows`` plan (see the module docstring).

    The table of a volume has ``2·D·W`` rows: row ``k·W + i`` is voxel (k, i) of the (z, x)
    plane, row ``D·W + k·W + i`` the extremum of voxels (k, i) and (k, i + 1) (never read for
    i = W − 1).

    Attributes:
        index: int64 ``(R, T)`` table rows, one per slab the ray crosses, T = the most slabs a
            ray crosses (≤ D); past ``count`` the ray's first tap is repeated.
        count: int64 ``(R,)`` slabs crossed (0: the ray misses the cube).
    """

    index: Tensor
    count: Tensor


def build_slab_plan(plan: RayPlan) -> SlabPlan | None:
    """The slab taps of an exact ``rows`` plan, or None where a ray meets more than two voxels,
    or two that are not x-neighbours, in some z-slab (|tan θ| > 1: use the plan itself).

    Raises:
        ValueError: if ``plan`` is not a ``rows`` plan with one tap of weight 1 per sample.
    """
    n_rays, n_samples, n_taps = plan.index.shape
    live = torch.arange(n_samples)[None, :] < plan.count[:, None]
    if plan.mode != "rows" or n_taps != 1 or not bool((plan.weight[live] == 1).all()):
        raise ValueError("plan must be an exact rows plan (one tap of weight 1 per sample)")
    depth, _, width = plan.volume_shape
    cell = plan.index[..., 0][live]
    ray = torch.arange(n_rays)[:, None].expand(n_rays, n_samples)[live]
    slab, x = cell // width, cell % width
    key = ray * depth + slab
    voxels = torch.zeros(n_rays * depth, dtype=torch.long).index_add_(0, key, torch.ones_like(key))
    x_lo = torch.full_like(voxels, width).scatter_reduce(0, key, x, "amin")
    x_hi = torch.full_like(voxels, -1).scatter_reduce(0, key, x, "amax")
    crossed = voxels > 0
    if bool((voxels > 2).any()) or bool((x_hi - x_lo + 1)[crossed].ne(voxels[crossed]).any()):
        return None
    k = torch.arange(depth).repeat(n_rays)
    row = torch.where(voxels == 2, depth * width, 0) + k * width + x_lo.clamp_max(width - 1)
    crossed, row = crossed.view(n_rays, depth), row.view(n_rays, depth)
    order = torch.argsort((~crossed).to(torch.int8), dim=1, stable=True)
    count = crossed.sum(dim=1)
    taps = max(1, int(count.max()) if count.numel() else 1)
    row = torch.gather(row, 1, order[:, :taps])
    first = torch.where(count[:, None] > 0, row[:, :1], torch.zeros_like(row[:, :1]))
    row = torch.where(torch.arange(taps)[None, :] < count[:, None], row, first)
    return SlabPlan(index=row.contiguous(), count=count)

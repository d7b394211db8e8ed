"""The kernels behind :class:`~torchstereo.render.Renderer`: one is chosen when it is built.

A kernel is an ``nn.Module`` holding what its gather needs as buffers (moved by ``.to()``) and
renders a whole batch of checked volumes (:meth:`_Kernel.render`):

- :class:`_GridKernel` (``backend="grid_sample"``): the volume resampled on each ray's samples
  by :func:`torch.nn.functional.grid_sample`, then reduced along the ray;
- :class:`_PlanKernel` (``backend="plan"``): a gather from the precomputed
  :class:`~torchstereo.render.plan.RayPlan`, one of ``points``, ``rays_pick``, ``rays``,
  ``rows_pick`` and ``rows_bag`` (its :attr:`~_PlanKernel.path`, fixed when it is built);
- :class:`_TableKernel` (exact MIP/MinIP of a ``rows`` plan): the taps of each ray gathered from
  a per-volume table of the (z, x) voxel rows (``rows_voxels``), and for slabs also of the
  pairwise extrema of x-neighbours (``rows_slabs``, :class:`~torchstereo.render.plan.SlabPlan`),
  into buffers reused by every chunk; its steps are the profiling hook
  :meth:`~torchstereo.render.Renderer.profile_steps`.

:func:`make_kernel` makes the one a :class:`KernelSpec` calls for; :func:`linear_matrix` is the
sparse A of the linear methods, from the plan alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchstereo.render.methods import BACKGROUND, RenderingMethod
from torchstereo.render.plan import (
    RayPlan,
    SlabPlan,
    build_slab_plan,
    inside,
    sample_parameters,
    unique_rotations,
    voxel_coordinates,
)
from torchstereo.render.rig import Rig

# Working-set budgets per chunk of the batch (bytes), measured on CPU (32³, β = 30°): small to
# stay in cache, larger where the voxel-major table's rows (one value per volume) must be long.
# The table paths: 1 MiB (two volumes at 32³) was fastest or within 2% of it at 16³ to 64³
# among 0.25–4 MiB, one thread.
_CPU_CHUNK_BYTES = {
    "gather": 3 << 20,
    "table": 1 << 20,
    "bag": 2 << 20,
    "rays_bag": 8 << 20,
    "rays_interp": 32 << 20,
    "grid_sample": 8 << 20,
}
_CUDA_CHUNK_BYTES = 1 << 30


@dataclass(frozen=True, eq=False)
class KernelSpec:
    """The checked arguments of a renderer that decide its kernel.

    Attributes:
        opacity: a per voxel hit (exact traversal, slices) or per sample, 1 − (1 − α)^(1/k).
        depth_indices: the slices read (``slice``, ``volume``), else None.
        camera_map: int64 ``(n_cameras,)``, the distinct view of each camera.
    """

    rig: Rig
    method: RenderingMethod
    backend: str
    interpolation: str
    samples_per_voxel: int
    opacity: float
    normalize: bool
    depth_indices: Tensor | None
    camera_map: Tensor
    chunk_bytes: int | None
    mip_taps: str

    @property
    def n_unique(self) -> int:
        """Distinct views rendered per slice (cameras with equal rotations share one)."""
        return int(self.camera_map.max()) + 1

    @property
    def views_per_camera(self) -> int:
        """D for ``volume``, else 1."""
        return self.rig.volume_shape[0] if self.method.all_slices else 1


class TableLayout(NamedTuple):
    """The row table of a MIP/MinIP renderer (:attr:`Renderer.table`): ``index`` the taps of
    each ray into the (z, x) rows ``(rays, taps)``; ``rows_transpose`` the gather that makes
    the rows from a volume's z-planes; ``untranspose`` the one that puts the rays back into
    image rows; ``pairs`` whether slabs of x-neighbour pairs follow the voxel rows; ``views``
    the distinct views rendered."""

    index: Tensor
    rows_transpose: Tensor | None
    untranspose: Tensor
    pairs: bool
    views: int


class Cache:
    """Values built once per key, at most ``keep`` of a kind (``key[0]``) kept. The dict is
    replaced whole and :meth:`get` returns the value it built, so threads rendering parts of a
    batch at once (the run loop) never see a half-updated cache."""

    def __init__(self) -> None:
        self.values: dict[tuple, object] = {}

    def get(self, key: tuple, build: Callable[[], object], *, keep: int = 1):
        value = self.values.get(key)
        if value is None:
            value = build()
            values = self.values
            same_kind = [k for k in values if k[0] == key[0]][-(keep - 1) :] if keep > 1 else []
            kept = {k: v for k, v in values.items() if k[0] != key[0] or k in same_kind}
            self.values = {**kept, key: value}
        return value


def coalesce_rows(index: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
    """Merge repeated indices within each row, summing their weights, and drop zero weights.

    ``index``/``weight``: ``(R, K)``. Returns ``(R, K′)`` with each row's distinct indices in
    increasing order, padded with index 0 and weight 0; K′ = max distinct per row (≥ 1).
    """
    n_rows = index.shape[0]
    n_cols = int(index.max()) + 1 if index.numel() else 1
    rows = torch.arange(n_rows)[:, None].expand_as(index)
    keep = weight != 0
    a = torch.sparse_coo_tensor(
        torch.stack([rows[keep], index[keep]]),
        weight[keep],
        (n_rows, n_cols),
        check_invariants=True,
    ).coalesce()
    r, c = a.indices()
    v = a.values()
    counts = torch.bincount(r, minlength=n_rows)
    width = max(1, int(counts.max()) if counts.numel() else 1)
    start = torch.cumsum(counts, 0) - counts
    pos = torch.arange(r.numel()) - start[r]
    out_index = torch.zeros(n_rows, width, dtype=torch.long)
    out_weight = torch.zeros(n_rows, width, dtype=weight.dtype)
    out_index[r, pos] = c
    out_weight[r, pos] = v
    return out_index, out_weight


def plan_weights(spec: KernelSpec, plan: RayPlan) -> Tensor:
    """Linear weights per tap, float64 ``(R, L, T)``: reduction × interpolation."""
    width = plan.length.shape[1]
    order = torch.arange(width).expand_as(plan.length)
    valid = order < plan.count[:, None]
    w = spec.method.weights(valid, order, plan.length, spec.opacity, spec.normalize)
    return w[..., None] * plan.weight


def linear_matrix(spec: KernelSpec, plan: RayPlan) -> Tensor:
    """The sparse A of a linear method, float64 COO ``(views·H′·W′, D·H·W)``, from ``plan``
    (:meth:`Renderer.matrix`)."""
    d, h, w = spec.rig.volume_shape
    hp, wp = spec.rig.image_shape
    values = plan_weights(spec, plan)  # (R, L, T)
    index = plan.index
    per_camera, n_unique = spec.views_per_camera, spec.n_unique
    if plan.mode == "rows":
        # Ray (u, i) of the (z, x) plane, read at y-rows row_index[j] by image row j:
        # (U, 1, W', L·T, 1) with (1, H', 1, 1, Ty) → (U, H', W', L·T, Ty).
        row_w = plan.row_weight * plan.row_valid[:, None].to(torch.float64)
        values = values.reshape(n_unique, 1, wp, -1, 1) * row_w.view(1, hp, 1, 1, -1)
        z, x = index // w, index % w
        zx = (z * (h * w) + x).reshape(n_unique, 1, wp, -1, 1)
        cols = zx + (plan.row_index * w).view(1, hp, 1, 1, -1)
    else:
        cols = index
    values = values.reshape(n_unique * per_camera, hp * wp, -1)
    cols = cols.reshape(n_unique * per_camera, hp * wp, -1)
    # Expand unique views to cameras: camera c uses unique view camera_map[c].
    view_of = (
        spec.camera_map.cpu()[:, None] * per_camera + torch.arange(per_camera)[None, :]
    ).reshape(-1)
    values = values[view_of]
    cols = cols[view_of]
    n_views = values.shape[0]
    rows = torch.arange(n_views * hp * wp).view(n_views, hp * wp, 1).expand_as(cols)
    keep = values != 0
    matrix = torch.sparse_coo_tensor(
        torch.stack([rows[keep], cols[keep]]),
        values[keep],
        (n_views * hp * wp, d * h * w),
        dtype=torch.float64,
        check_invariants=True,
    )
    return matrix.coalesce()


class _Kernel(nn.Module):
    """What every kernel shares: the batch loop in chunks, the pixels whose ray misses the
    cube, and the copy of shared views to the cameras that see them."""

    #: The gather, as :attr:`Renderer.path` names it.
    path: str
    #: The row table (:class:`_TableKernel` only).
    table: TableLayout | None = None
    slab_plan: SlabPlan | None = None

    def __init__(self, spec: KernelSpec) -> None:
        super().__init__()
        self.spec = spec
        self.cache = Cache()
        self.n_unique = spec.n_unique
        self.views = self.n_unique * spec.views_per_camera
        self.register_buffer("camera_map", spec.camera_map, persistent=False)

    def set_pixel_valid(self, valid: Tensor) -> None:
        """The pixels whose ray meets the cube; the others are :data:`BACKGROUND`."""
        self.all_valid = bool(valid.all())
        self.register_buffer("pixel_valid", valid, persistent=False)

    @property
    def device(self) -> torch.device:
        return self.pixel_valid.device

    def cast(self, name: str, dtype: torch.dtype) -> Tensor:
        """Buffer ``name`` (kept in float64) in the data dtype, converted once per device."""
        t = getattr(self, name)
        if t.dtype == dtype:
            return t
        return self.cache.get((name, dtype, t.device, t.data_ptr()), lambda: t.to(dtype))

    def render(self, x: Tensor) -> Tensor:
        """Checked volumes ``(B, D, H, W)`` → ``(B, views, H′, W′)`` images."""
        batch = x.shape[0]
        hp, wp = self.spec.rig.image_shape
        out = x.new_empty(batch, self.views, hp, wp)
        self.render_into(x, out, self.chunk_size(batch, x.device))
        if not self.all_valid:
            mask = self.pixel_valid.reshape(1, -1, hp, wp)
            out = out.masked_fill(~mask, BACKGROUND)
        if self.n_unique < self.spec.rig.n_cameras:
            out = out.view(batch, self.n_unique, self.spec.views_per_camera, hp, wp)
            out = out.index_select(1, self.camera_map).reshape(batch, -1, hp, wp)
        return out

    def render_into(self, x: Tensor, out: Tensor, step: int) -> None:
        """The distinct views of ``x`` into ``out``, ``step`` volumes at a time."""
        for b0 in range(0, x.shape[0], step):
            out[b0 : b0 + step] = self.render_chunk(x[b0 : b0 + step])

    def render_chunk(self, xb: Tensor) -> Tensor:
        raise NotImplementedError

    def working_set(self, device: torch.device) -> tuple[str, int]:
        """The budget's name in :data:`_CPU_CHUNK_BYTES` and the bytes one volume touches."""
        raise NotImplementedError

    def chunk_size(self, batch: int, device: torch.device) -> int:
        """Volumes per chunk: the working set of one chunk stays within the budget (cache-sized
        on CPU, where the gathers are memory-bound; large on CUDA)."""
        key, per_volume = self.working_set(device)
        if self.spec.chunk_bytes is not None:
            budget = self.spec.chunk_bytes
        elif device.type == "cuda":
            budget = _CUDA_CHUNK_BYTES
        else:
            budget = _CPU_CHUNK_BYTES[key]
        return int(max(1, min(batch, budget // max(per_volume, 1))))

    def profile_steps(self, chunk: Tensor) -> tuple[dict[str, Callable[[], None]], Tensor]:
        raise ValueError(f"path {self.path} has no table steps (exact MIP/MinIP only)")


class _GridKernel(_Kernel):
    """``grid_sample`` on each ray's samples (border padding inside the cube, samples outside
    masked), then the method's reduction along the ray."""

    path = "grid_sample"

    def __init__(self, spec: KernelSpec) -> None:
        super().__init__(spec)
        rig = spec.rig
        rotations, _ = unique_rotations(rig)
        if spec.depth_indices is not None:
            depths = spec.depth_indices.to(torch.float64) + 0.5 - rig.volume_shape[0] / 2.0
            q = rig.camera_depth_points(depths)  # (K, H', W', 3) camera frame
            points = torch.einsum("uab,khwb->ukhwa", rotations, q)
        else:
            t = sample_parameters(rig, spec.samples_per_voxel)
            o_cam, w_cam = rig.camera_origins(), rig.camera_directions()
            q = o_cam[None] + t[:, None, None, None] * w_cam[None]  # (S, H', W', 3)
            points = torch.einsum("uab,shwb->ushwa", rotations, q)
        n_unique, n_samples = points.shape[:2]
        valid = inside(voxel_coordinates(points, rig.volume_shape), rig.volume_shape)
        d, h, w = rig.volume_shape
        scale = torch.tensor([2.0 / w, 2.0 / h, 2.0 / d], dtype=torch.float64)
        grid = (points * scale).reshape(1, n_unique * n_samples, *rig.image_shape, 3)
        self.register_buffer("grid", grid, False)
        self.register_buffer("sample_valid", valid, False)
        self.n_samples = n_samples
        weights = None
        if spec.method.is_linear and spec.depth_indices is None:
            weights = self._sample_weights(valid)
        self.register_buffer("sample_weight", weights, False)
        self.set_pixel_valid(valid.any(dim=1) if spec.depth_indices is None else valid)

    def _sample_weights(self, valid: Tensor) -> Tensor:
        """The linear weight of each sample, float64 ``(U, S, H′, W′)``."""
        spec, n_samples = self.spec, self.n_samples
        order = torch.cumsum(valid.to(torch.long), dim=1) - 1
        length = torch.full(valid.shape, 1.0 / spec.samples_per_voxel, dtype=torch.float64)
        wts = spec.method.weights(
            valid.permute(0, 2, 3, 1).reshape(-1, n_samples),
            order.permute(0, 2, 3, 1).reshape(-1, n_samples),
            length.permute(0, 2, 3, 1).reshape(-1, n_samples),
            spec.opacity,
            spec.normalize,
        )
        return wts.view(valid.shape[0], *spec.rig.image_shape, n_samples).permute(0, 3, 1, 2)

    def grid_for(self, dtype: torch.dtype) -> Tensor:
        """The sampling grid in ``dtype``. For ``"nearest"`` it is nudged by ε = 16·eps·max(D,
        H, W) voxels towards +x, +y, +z: ``grid_sample`` rounds half to even, and the nudge makes
        points lying exactly on a voxel face (pixel ratios such as 0.5 or 1.5) read the voxel on
        the positive side, as the plan's half-open voxels do."""

        def build() -> Tensor:
            grid = self.grid
            if self.spec.interpolation == "nearest":
                d, h, w = self.spec.rig.volume_shape
                eps = 16.0 * torch.finfo(dtype).eps * max(d, h, w)
                step = torch.tensor([2.0 / w, 2.0 / h, 2.0 / d], dtype=grid.dtype)
                grid = grid + eps * step.to(grid.device)
            return grid.to(dtype)

        return self.cache.get(("grid", dtype, self.grid.device, self.grid.data_ptr()), build)

    def working_set(self, device: torch.device) -> tuple[str, int]:
        hp, wp = self.spec.rig.image_shape
        return "grid_sample", 8 * self.grid.shape[1] * hp * wp

    def render_chunk(self, xb: Tensor) -> Tensor:
        c = xb.shape[0]
        hp, wp = self.spec.rig.image_shape
        mode = "nearest" if self.spec.interpolation == "nearest" else "bilinear"
        s = F.grid_sample(
            xb.unsqueeze(0),
            self.grid_for(xb.dtype),
            mode=mode,
            padding_mode="border",
            align_corners=False,
        )
        if self.spec.depth_indices is not None:
            return s.view(c, -1, hp, wp)
        s = s.view(c, self.n_unique, self.n_samples, hp, wp)
        if self.spec.method.is_linear:
            return (s * self.cast("sample_weight", s.dtype)).sum(dim=2)
        extremum = self.spec.method.extremum
        s = s.masked_fill(~self.sample_valid, extremum.loses)
        return extremum.reduce(s, dim=2)


class _PlanKernel(_Kernel):
    """A gather from the precomputed plan, chosen once (:attr:`path`):

    - ``rows_pick`` (MIP/MinIP, one tap per sample, Ω4 = y): per volume, the rows of H′
      values at each (z, x) are gathered by ``index_select`` and reduced with ``amax``;
    - ``rows_bag`` (linear methods or trilinear MIP/MinIP, Ω4 = y): ``embedding_bag`` over a
      table of (volume, z, x) rows of H′ values, with weights (linear: reduction ×
      interpolation per ray; otherwise interpolation per sample, then ``amax``);
    - ``rays_pick``, ``rays`` (any other rig): the same over whole 3D rays, with a voxel-major
      table for ``rays``;
    - ``points`` (``slice``/``volume``): one gathered point per pixel.
    """

    def __init__(self, spec: KernelSpec, plan: RayPlan) -> None:
        super().__init__(spec)
        n_rays, width, taps = plan.index.shape
        self.shape = (n_rays, width, taps)
        if spec.method.is_linear:
            # One weight per distinct voxel of each ray: the row of A (trilinear samples share
            # corners, so this is several times shorter than samples × taps).
            source = plan.index.reshape(n_rays, width * taps)
            index, w = coalesce_rows(source, plan_weights(spec, plan).reshape(n_rays, -1))
            self.shape = (n_rays, 1, index.shape[1])
        elif taps == 1:
            index, w = plan.index.reshape(-1), None
        else:
            index = plan.index.reshape(n_rays * width, taps)
            w = plan.weight.reshape(n_rays * width, taps)
        self.register_buffer("index", index, False)
        self.register_buffer("tap_weight", w, False)
        self._setup_rows(plan)
        self.set_pixel_valid(plan.pixel_valid())
        pick = not spec.method.is_linear and w is None
        if spec.depth_indices is not None:
            self.path = "points"
        elif not self.rows:
            self.path = "rays_pick" if pick else "rays"
        else:
            self.path = "rows_pick" if pick else "rows_bag"
        self.render_chunk = getattr(self, "_" + self.path)

    def _setup_rows(self, plan: RayPlan) -> None:
        """The y-rows each image row reads, for ``rows`` plans.

        The (z, x) row tables are made by one gather per z-plane that transposes it and picks
        the image rows: element x·H′ + j of a transposed plane is element row_index[j]·W + x
        of the plane. A gather transposes a 32² plane about twice as fast as a strided copy
        on CPU. Image rows that interpolate between voxel rows are resampled first instead.
        """
        self.rows = plan.mode == "rows"
        self.row_resample = False
        if self.rows:
            self.row_resample = plan.row_index.shape[1] > 1
            self.register_buffer("row_index", plan.row_index.reshape(-1), False)
            self.register_buffer("row_weight", plan.row_weight, False)
        transpose = None
        if self.rows and not self.row_resample:
            w = self.spec.rig.volume_shape[2]
            rows = plan.row_index[:, 0]
            transpose = (rows[None, :] * w + torch.arange(w)[:, None]).reshape(-1)
        self.register_buffer("rows_transpose", transpose, False)

    def working_set(self, device: torch.device) -> tuple[str, int]:
        d, h, w = self.spec.rig.volume_shape
        hp = self.spec.rig.image_shape[0]
        n_rays, width, taps = self.shape
        linear = self.spec.method.is_linear
        if self.path == "points":
            return "bag", 4 * d * h * w + 4 * n_rays * taps
        if self.path == "rays_pick":
            return "gather", 4 * (d * h * w + n_rays * width)
        if self.path == "rays":
            # The voxel-major table has rows of c values: a wider chunk gathers longer rows.
            return (
                "rays_bag" if linear else "rays_interp",
                4 * d * h * w + 4 * n_rays * (1 if linear else width),
            )
        if self.path == "rows_pick":
            return "gather", 4 * hp * (d * w + n_rays * width)
        # Table copy and output rows; the expanded bag index and weights of the chunk
        # (cached) stream through once, and count only against the large CUDA budget.
        bags = n_rays if linear else n_rays * width
        per_volume = 4 * hp * (d * w + bags)
        if device.type == "cuda":
            per_volume += 12 * bags * self.index.shape[1]
        return ("bag" if linear else "gather"), per_volume

    def _reduce_along(self, samples: Tensor, dim: int) -> Tensor:
        """The non-linear reduction x of the samples along each ray (the method's extremum)."""
        return self.spec.method.extremum.reduce(samples, dim=dim)

    def _points(self, xb: Tensor) -> Tensor:
        c, d, h, w = xb.shape
        hp, wp = self.spec.rig.image_shape
        n_rays, _, taps = self.shape
        x = xb.reshape(c, d * h * w)
        if taps == 1:
            return x.index_select(1, self.index.reshape(-1)).view(c, self.views, hp, wp)
        samples = x.index_select(1, self.index.reshape(-1)).view(c, n_rays, taps)
        weight = self.cast("tap_weight", x.dtype)
        return (samples * weight).sum(dim=-1).view(c, self.views, hp, wp)

    def _rays_pick(self, xb: Tensor) -> Tensor:
        c, d, h, w = xb.shape
        hp, wp = self.spec.rig.image_shape
        n_rays, width, _ = self.shape
        samples = xb.reshape(c, d * h * w).index_select(1, self.index)
        return self._reduce_along(samples.view(c, n_rays, width), dim=2).view(c, self.views, hp, wp)

    def _rays(self, xb: Tensor) -> Tensor:
        c, d, h, w = xb.shape
        hp, wp = self.spec.rig.image_shape
        n_rays, width, _ = self.shape
        x = xb.reshape(c, d * h * w).t().contiguous()  # (M, c): voxel-major
        weight = self.cast("tap_weight", x.dtype)
        y = F.embedding_bag(self.index, x, per_sample_weights=weight, mode="sum")
        if not self.spec.method.is_linear:
            y = self._reduce_along(y.view(n_rays, width, c), dim=1)
        return y.t().reshape(c, self.views, hp, wp)

    def _row_table(self, xb: Tensor) -> Tensor:
        """Per volume, a table ``(c, D·W, H′)`` of (z, x) rows holding the H′ image-row values
        of that column."""
        c, d, h, w = xb.shape
        hp = self.spec.rig.image_shape[0]
        if self.row_resample:
            ty = self.row_weight.shape[1]
            xb = xb.index_select(2, self.row_index).view(c, d, hp, ty, w)
            xb = (xb * self.cast("row_weight", xb.dtype).view(1, 1, hp, ty, 1)).sum(dim=3)
            return xb.transpose(2, 3).reshape(c, d * w, hp)
        return xb.reshape(c * d, h * w).index_select(1, self.rows_transpose).view(c, d * w, hp)

    def _rows_pick(self, xb: Tensor) -> Tensor:
        c = xb.shape[0]
        hp, wp = self.spec.rig.image_shape
        n_rays, width, _ = self.shape
        samples = self._row_table(xb).index_select(1, self.index).view(c, n_rays, width, hp)
        y = self._reduce_along(samples, dim=2)
        return y.view(c, self.views, wp, hp).transpose(2, 3)

    def _rows_bag(self, xb: Tensor) -> Tensor:
        c, d, _, w = xb.shape
        hp, wp = self.spec.rig.image_shape
        n_rays, width, _ = self.shape
        x = self._row_table(xb)
        index, weight = self._expanded(c, d * w, x.dtype)
        y = F.embedding_bag(index, x.view(c * d * w, hp), per_sample_weights=weight, mode="sum")
        if not self.spec.method.is_linear:
            y = self._reduce_along(y.view(c, n_rays, width, hp), dim=2)
        return y.view(c, self.views, wp, hp).transpose(2, 3)

    def _expanded(self, n_volumes: int, stride: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """Bag indices and weights of ``n_volumes`` volumes stacked in one table of ``stride``
        rows each (volume b's rows start at b·stride); cached per chunk size."""
        weight = self.cast("tap_weight", dtype)

        def build() -> tuple[Tensor, Tensor]:
            bags, taps = self.index.shape
            offset = torch.arange(n_volumes, device=self.index.device) * stride
            index = (self.index[None] + offset.view(-1, 1, 1)).reshape(n_volumes * bags, taps)
            weights = weight.expand(n_volumes, bags, taps).reshape(n_volumes * bags, taps)
            return index, weights.contiguous()

        key = ("expanded", n_volumes, dtype, weight.device, weight.data_ptr())
        return self.cache.get(key, build, keep=2)


def table_taps(spec: KernelSpec, plan: RayPlan) -> tuple[Tensor, SlabPlan | None, bool] | None:
    """The taps of each ray into the table of an exact MIP/MinIP ``rows`` plan, its slab plan
    (None where slabs do not apply) and whether the taps are slabs; None: no table.

    The table of a volume has the D·W (z, x) rows of H′ image-row values, then for slabs the
    D·W pairwise extrema of x-neighbours (:class:`~torchstereo.render.plan.SlabPlan`).
    ``"auto"`` counts the rows a volume reads: one per tap of each ray, plus the D·(W − 1)
    pairs computed for slabs (a pair costs about what a gathered row does: each moves three
    rows of H′ values through the cache).
    """
    extremum = spec.method.extremum
    exact_rows = plan.mode == "rows" and spec.interpolation == "exact"
    if spec.mip_taps == "plan" or not exact_rows or extremum is None:
        return None
    index, pairs, slab_plan = plan.index[..., 0], False, None
    if spec.mip_taps != "voxels" and extremum.pairwise is not None:
        slab_plan = build_slab_plan(plan)
    if slab_plan is not None:
        d, _, w = spec.rig.volume_shape
        slab_rows = slab_plan.index.numel() + d * (w - 1)
        if spec.mip_taps == "slabs" or slab_rows < index.numel():
            index, pairs = slab_plan.index, True
    return index, slab_plan, pairs


class _TableKernel(_PlanKernel):
    """Exact MIP/MinIP of a ``rows`` plan from the per-volume table of (z, x) rows
    (``rows_voxels``), with the pairwise extrema of x-neighbours for slabs (``rows_slabs``).

    The table paths write into buffers (``out=``), which autograd does not follow: volumes that
    require a gradient take the plan's own gather (``rows_pick``), which gives the same pixels.
    """

    def __init__(
        self,
        spec: KernelSpec,
        plan: RayPlan,
        index: Tensor,
        slab_plan: SlabPlan | None,
        pairs: bool,
    ) -> None:
        super().__init__(spec, plan)
        self.path = "rows_slabs" if pairs else "rows_voxels"
        self.slab_plan, self.pairs = slab_plan, pairs
        hp, wp = spec.rig.image_shape
        # Table row (z, x) holds the image rows j of voxel column (z, row_index[j], x), made by
        # the transposing gather ``rows_transpose``; rays go back into image rows by another.
        untranspose = (torch.arange(wp)[None, :] * hp + torch.arange(hp)[:, None]).reshape(-1)
        self.register_buffer("table_index", index.contiguous(), False)
        self.register_buffer("table_untranspose", untranspose, False)

    @property
    def table(self) -> TableLayout:
        return TableLayout(
            index=self.table_index,
            rows_transpose=self.rows_transpose,
            untranspose=self.table_untranspose,
            pairs=self.pairs,
            views=self.n_unique,
        )

    def working_set(self, device: torch.device) -> tuple[str, int]:
        # The table (voxels, and pairs), the gathered taps, the reduced rays.
        d, _, w = self.spec.rig.volume_shape
        hp = self.spec.rig.image_shape[0]
        halves = 2 if self.pairs else 1
        table_taps = self.table_index.shape[1]
        return "table", 4 * hp * (halves * d * w + self.shape[0] * (table_taps + 1))

    def render_into(self, x: Tensor, out: Tensor, step: int) -> None:
        if x.requires_grad and torch.is_grad_enabled():
            super().render_into(x, out, step)
            return
        batch = x.shape[0]
        work = self.workspace(step, x)
        full = batch - batch % step
        render = _TableChunk(self, x, out, step, work).render
        for b0 in range(0, full, step):
            render(b0)
        if full < batch:
            _TableChunk(self, x, out, batch - full, work).render(full)

    def table_rows(self, step: int) -> Tensor:
        """Rows of the chunk table ``(halves, step, D·W)`` (each volume's voxels, then its
        pairs) read by the taps of ``step`` volumes, volume-major; cached per chunk size."""
        index = self.table_index

        def build() -> Tensor:
            d, _, w = self.spec.rig.volume_shape
            half, row = index // (d * w), index % (d * w)
            volume = torch.arange(step, device=index.device).view(step, 1, 1)
            return ((half[None] * step + volume) * (d * w) + row[None]).reshape(-1)

        return self.cache.get(("table_rows", step, index.device), build, keep=2)

    def workspace(self, step: int, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Buffers of one chunk of ``step`` volumes, reused by every chunk of a batch: the
        table ``(halves, step, D, W, H′)``, the gathered taps and the reduced rays."""
        d, _, w = self.spec.rig.volume_shape
        hp = self.spec.rig.image_shape[0]
        n_rays, taps = self.table_index.shape
        table = like.new_empty(2 if self.pairs else 1, step, d, w, hp)
        return table, like.new_empty(step * n_rays * taps, hp), like.new_empty(step, n_rays, hp)

    def profile_steps(self, chunk: Tensor) -> tuple[dict[str, Callable[[], None]], Tensor]:
        c = chunk.shape[0]
        hp, wp = self.spec.rig.image_shape
        images = chunk.new_empty(c, self.n_unique, hp, wp)
        steps = _TableChunk(self, chunk, images, c, self.workspace(c, chunk)).steps()
        return {name: partial(run, 0) for name, run in steps.items()}, images


class _TableChunk:
    """The steps that render volumes ``first : first + step`` of ``x`` ``(B, D, H, W)`` into
    ``out`` ``(B, views, H′, W′)`` from the table, in order, each ``step(first)``.

    Per volume: the (z, x) rows of H′ image-row values (:meth:`transpose`: one gather
    transposes each z-plane and picks the image rows), for slabs the pairwise extrema of
    x-neighbours beside them (:meth:`pairwise`), then each ray's taps gathered (:meth:`gather`)
    and reduced (:meth:`reduce`, Eq. 14), and the rays transposed back into image rows
    (:meth:`untranspose`). Every view of the workspace is made here once, so that a step is one
    kernel call: made per chunk, the views, buffer look-ups and cache key cost a third of the
    kernels' time at 32³ (docs/RESULTS.md, "Measurements behind the code's choices").
    """

    def __init__(
        self, kernel: _TableKernel, x: Tensor, out: Tensor, step: int, work: tuple
    ) -> None:
        b, d, h, w = x.shape
        hp, wp = kernel.spec.rig.image_shape
        table, samples, reduced = work
        n_rays, taps = kernel.table_index.shape
        views = kernel.n_unique
        self.step, self.depth, self.views = step, d, views
        self.extremum = kernel.spec.method.extremum
        self.pairs = kernel.pairs
        self.planes = table[0, :step].view(step * d, w * hp)
        voxels = table[0, :step]
        self.left, self.right, self.pair_out = voxels[:, :, :-1], voxels[:, :, 1:], None
        if self.pairs:
            self.pair_out = table[1, :step, :, :-1]
        self.rows = kernel.table_rows(table.shape[1])[: step * n_rays * taps]
        self.picked = samples[: step * n_rays * taps]
        self.rows_of_table = table.view(-1, hp)
        self.per_ray = self.picked.view(step, n_rays, taps, hp)
        self.rays_out = reduced[:step]
        self.rays = self.rays_out.view(step * views, wp * hp)
        self.transpose_index = kernel.rows_transpose
        self.untranspose_index = kernel.table_untranspose
        self.source = x.reshape(b * d, h * w)
        self.images = out.view(b * views, hp * wp)

    def steps(self) -> dict[str, Callable[[int], None]]:
        """The steps by name, in order."""
        names = ("transpose", "pairwise") if self.pairs else ("transpose",)
        names += ("gather", "reduce", "untranspose")
        return {name: getattr(self, name) for name in names}

    def render(self, first: int) -> None:
        """Every step, in order."""
        self.transpose(first)
        if self.pairs:
            self.pairwise(first)
        self.gather(first)
        self.reduce(first)
        self.untranspose(first)

    def transpose(self, first: int) -> None:
        d, step = self.depth, self.step
        source = self.source[first * d : (first + step) * d]
        torch.index_select(source, 1, self.transpose_index, out=self.planes)

    def pairwise(self, first: int) -> None:
        self.extremum.pairwise(self.left, self.right, out=self.pair_out)

    def gather(self, first: int) -> None:
        torch.index_select(self.rows_of_table, 0, self.rows, out=self.picked)

    def reduce(self, first: int) -> None:
        self.extremum.reduce(self.per_ray, dim=2, out=self.rays_out)

    def untranspose(self, first: int) -> None:
        views, step = self.views, self.step
        out = self.images[first * views : (first + step) * views]
        torch.index_select(self.rays, 1, self.untranspose_index, out=out)


def make_kernel(spec: KernelSpec, ray_plan: Callable[[], RayPlan]) -> _Kernel:
    """The kernel of ``spec``; ``ray_plan()`` gives the plan (not called for ``grid_sample``)."""
    if spec.backend == "grid_sample":
        return _GridKernel(spec)
    plan = ray_plan()
    taps = table_taps(spec, plan)
    if taps is None:
        return _PlanKernel(spec, plan)
    return _TableKernel(spec, plan, *taps)

"""The visualization operator S (Eq. 8–16): voxel cubes g → the images g′ each camera sees.

``S(g){R0{x, w}, Ω}``: the rig (:class:`~torchstereo.render.rig.Rig`) fixes Ω and the rays w
(Eq. 12–13); the method fixes the rendering algorithm x, i.e. the reduction along each ray:

- ``"mip"``, Eq. (14): x = max over the samples on the ray; ``"minip"``: the minimum;
- ``"sum"``: the line integral Σ ℓᵢ cᵢ (chord lengths ℓᵢ for the exact traversal, 1/k for k
  samples per voxel), the X-ray transform of "voxels as boxes";
- ``"absorption"``, Eq. (15)–(16), front-to-back emission–absorption with constant opacity α.
  The printed ψ(xᵢ, xᵢ₊₁) = Color(xᵢ)·α + Color(xᵢ₊₁)·(1 − α) is ambiguous (applied literally
  as a running blend it weighs the farthest voxels most for small α); implemented is the usual
  front-to-back recursion
  C₀ = 0, τ₀ = 1, Cᵢ₊₁ = Cᵢ + τᵢ·a·cᵢ, τᵢ₊₁ = τᵢ·(1 − a), that is

      C = Σᵢ cᵢ · a · (1 − a)^i,     i = 0 for the sample nearest the camera,

  over a background of 0 behind the volume (docs/design.md, Rendering). For the exact traversal
  a = α per voxel hit; for sampled rays a = 1 − (1 − α)^(1/k) per sample, so that the opacity
  per voxel length stays α. α = 1 shows only the first voxel hit (Ideal2D, Stereo_2D). As α → 0,
  C/α → Σᵢ cᵢ (the sampled form tends to the line integral). With ``normalize=True`` C is
  divided by the accumulated opacity Σᵢ a(1 − a)^i = 1 − (1 − a)^n, a weighted mean along the
  ray that tends to the plain mean of the samples as α → 0 and is unchanged at α = 1;
- ``"slice"``: the image of one slice (``slice_index``, the middle one D // 2 by default), as
  ssCHO / Ideal2D: each pixel reads the point of its ray at camera depth z = k + 0.5 − D/2, so
  at β = 0 and Ω1 = 1 it is ``volume[:, k]``; views = cameras;
- ``"volume"``: all D slices that way (Ideal3D); views = cameras × D (D for one camera).

Each method is described once, by a :class:`RenderingMethod` in :data:`RENDERING_METHODS`
(:mod:`torchstereo.render.methods`): linear with its per-sample weights, or non-linear with its
extremum (max, min), and whether it reads depth slices instead of walking its rays. The
renderer, its kernels and the reference renderer (:mod:`torchstereo.testing.render`) read that
table alone, so a new method is one entry (plus its weights if it is linear).

Samples outside the cube never contribute; a pixel whose ray misses the cube (or whose slice
point is outside it) is :data:`BACKGROUND` = 0, the mean of the data-unit white noise.
All methods but MIP/MinIP are linear in g with weights fixed by the rig: ``matrix()`` returns
the sparse A with S(g) = A·g, so a known covariance maps to A K Aᵀ, and ``adjoint()`` is Aᵀ.

Backends (same interface, same sample positions):

- ``"plan"``: what every ray reads is precomputed once per rig
  (:mod:`torchstereo.render.plan`): the exact Amanatides–Woo traversal (``interpolation="exact"``,
  its default) or sampled positions with nearest/trilinear weights. A batch is then a gather
  plus a reduction (``index_select`` + ``amax``) or a weighted gather-sum (``embedding_bag``).
  With Ω4 = y and orthographic rays the plan is one (z, x) table shared by all rows; cameras with
  equal rotations (β = 0) are rendered once and copied. Exact MIP/MinIP of such rigs gathers
  from a table built once per volume, of the (z, x) voxel rows, and for |β/2| ≤ 45° also of
  the pairwise extrema of x-neighbours, which turn each z-slab of a ray into one tap
  (:class:`~torchstereo.render.plan.SlabPlan`): ``mip_taps`` picks one tap per voxel or per
  slab, or the plan's own gather (the reference); all give the same pixels, bit for bit.
- ``"grid_sample"``: the reference design: resample the volume on each ray's samples with
  :func:`torch.nn.functional.grid_sample` (``"nearest"`` or ``"trilinear"``, its default;
  border padding inside the cube, samples outside masked) and reduce along the ray.

Example:
    >>> import torch
    >>> rig = Rig(n_cameras=2, beta=0.0, size=8)
    >>> g = torch.randn(3, 8, 8, 8, generator=torch.Generator().manual_seed(0))
    >>> bool(torch.equal(Renderer(rig=rig)(g)[:, 0], g.amax(dim=1)))
    True
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchstereo.render.methods import (
    BACKGROUND,
    LINEAR_METHODS,
    MAXIMUM,
    METHODS,
    MINIMUM,
    RENDERING_METHODS,
    Extremum,
    RayWeights,
    RenderingMethod,
    absorption_weights,
    path_length_weights,
    ray_weights,
    rendering_method,
    sample_opacity,
    unit_weights,
)
from torchstereo.render.plan import (
    INTERPOLATIONS,
    RayPlan,
    SlabPlan,
    build_depth_plan,
    build_plan,
    build_slab_plan,
    inside,
    sample_parameters,
    unique_rotations,
    voxel_coordinates,
)
from torchstereo.render.plan_cache import cached_plan, resolve_cache_dir
from torchstereo.render.rig import Rig, as_int

__all__ = [
    "BACKENDS",
    "BACKGROUND",
    "LINEAR_METHODS",
    "MAXIMUM",
    "METHODS",
    "MINIMUM",
    "MIP_TAPS",
    "RENDERING_METHODS",
    "Extremum",
    "RayWeights",
    "Renderer",
    "RenderingMethod",
    "TableLayout",
    "absorption_weights",
    "path_length_weights",
    "ray_weights",
    "rendering_method",
    "sample_opacity",
    "unit_weights",
]

BACKENDS = ("plan", "grid_sample")
#: Taps of exact MIP/MinIP with Ω4 = y orthographic rays (``Renderer(mip_taps=...)``).
MIP_TAPS = ("auto", "slabs", "voxels", "plan")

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

#: Held while a renderer builds its plan or grid (:meth:`Renderer.build`), so that threads
#: rendering with one renderer never build it twice.
_BUILD_LOCK = threading.RLock()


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


def _names(has: Callable[[RenderingMethod], bool]) -> str:
    """The methods with a property, quoted and joined with " or " (for error messages)."""
    return " or ".join(repr(name) for name, m in RENDERING_METHODS.items() if has(m))


class Renderer(nn.Module):
    """S: ``(B, D, H, W)`` volumes → ``(B, views, H′, W′)`` images (see the module docstring).

    Args:
        rig: the cameras (Ω1–Ω4, projection).
        method: one of :data:`METHODS`.
        alpha: constant opacity α in (0, 1] of ``"absorption"``.
        backend: ``"plan"`` (default) or ``"grid_sample"``.
        interpolation: ``"exact"`` (voxel traversal; ``plan`` only, its default), ``"nearest"``
            or ``"trilinear"`` (the ``grid_sample`` default). For ``slice``/``volume``,
            ``"exact"`` reads the voxel containing the point, like ``"nearest"``.
        samples_per_voxel: k ≥ 1 samples per unit length along sampled rays (unused by
            ``"exact"`` and by ``slice``/``volume``).
        slice_index: slice of ``"slice"``, in [0, D); default D // 2.
        normalize: ``"absorption"`` only: divide by the accumulated opacity.
        chunk_bytes: working-set budget per chunk of the batch; default small on CPU (cache),
            large on CUDA.
        mip_taps: exact MIP/MinIP of an orthographic Ω4 = y rig (one of :data:`MIP_TAPS`):
            ``"slabs"`` gathers one tap per z-slab from the table of voxels and pairwise
            extrema of x-neighbours (where a slab holds at most two voxels of a ray,
            |tan(β/2)| ≤ 1; ``"voxels"`` elsewhere), ``"voxels"`` one tap per voxel from the
            table of voxels, ``"plan"`` the plan's own gather (the reference); ``"auto"`` (the
            default) whichever of slabs and voxels reads fewer table rows. The same pixels in
            every case; other renderers ignore it.
        plan_cache: where plans that take long to build are kept across runs
            (:mod:`torchstereo.render.plan_cache`): None or True the user's cache folder
            (``$TORCHSTEREO_PLAN_CACHE``, else ``~/.cache/torchstereo/plans``), a folder, or
            False / ``"off"`` for none. The same plan either way.
    """

    def __init__(
        self,
        *,
        rig: Rig,
        method: str = "mip",
        alpha: float = 1.0,
        backend: str = "plan",
        interpolation: str | None = None,
        samples_per_voxel: int = 1,
        slice_index: int | None = None,
        normalize: bool = False,
        chunk_bytes: int | None = None,
        mip_taps: str = "auto",
        plan_cache: str | os.PathLike | bool | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(rig, Rig):
            raise ValueError(f"rig must be a torchstereo.render.Rig, got {type(rig).__name__}")
        entry = rendering_method(method)
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if interpolation is None:
            interpolation = "exact" if backend == "plan" else "trilinear"
        if interpolation not in INTERPOLATIONS:
            raise ValueError(
                f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}"
            )
        if backend == "grid_sample" and interpolation == "exact":
            raise ValueError(
                "interpolation='exact' (voxel traversal) needs backend='plan'; "
                "grid_sample takes 'nearest' or 'trilinear'"
            )
        try:
            alpha = float(alpha)
        except (TypeError, ValueError):
            raise ValueError(f"alpha must be in (0, 1], got {alpha!r}") from None
        if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
            raise ValueError(f"alpha must be in (0, 1], got {alpha!r}")
        if as_int(samples_per_voxel) is None or as_int(samples_per_voxel) < 1:
            raise ValueError(f"samples_per_voxel must be an int >= 1, got {samples_per_voxel!r}")
        samples_per_voxel = as_int(samples_per_voxel)
        depth = rig.volume_shape[0]
        if slice_index is not None:
            if not entry.reads_one_slice:
                raise ValueError(
                    f"slice_index applies only to method={_names(lambda m: m.reads_one_slice)}, "
                    f"got method={method!r}"
                )
            if as_int(slice_index) is None or not 0 <= as_int(slice_index) < depth:
                raise ValueError(f"slice_index must be an int in [0, {depth}), got {slice_index!r}")
            slice_index = as_int(slice_index)
        if normalize and not entry.normalizable:
            raise ValueError(
                f"normalize applies only to method={_names(lambda m: m.normalizable)}, "
                f"got {method!r}"
            )
        if chunk_bytes is not None:
            if as_int(chunk_bytes) is None or as_int(chunk_bytes) < 1:
                raise ValueError(f"chunk_bytes must be a positive int, got {chunk_bytes!r}")
            chunk_bytes = as_int(chunk_bytes)
        if mip_taps not in MIP_TAPS:
            raise ValueError(f"mip_taps must be one of {MIP_TAPS}, got {mip_taps!r}")
        self._plan_cache = resolve_cache_dir(plan_cache)

        self.rig = rig
        self.method = method
        self.rendering_method = entry
        self.alpha = alpha
        self.backend = backend
        self.interpolation = interpolation
        self.samples_per_voxel = samples_per_voxel
        if entry.reads_one_slice and slice_index is None:
            slice_index = depth // 2
        self.slice_index = slice_index
        self.normalize = bool(normalize)
        self.chunk_bytes = chunk_bytes
        self.mip_taps = mip_taps
        self._sampled = interpolation != "exact" and not entry.reads_slices
        self._opacity = sample_opacity(alpha, samples_per_voxel) if self._sampled else alpha
        _, camera_map = unique_rotations(rig)
        self.register_buffer("_camera_map", camera_map, persistent=False)
        self._n_unique = int(camera_map.max()) + 1
        self._depth_indices: Tensor | None = None
        if entry.all_slices:
            self._depth_indices = torch.arange(depth)
        elif entry.reads_slices:
            self._depth_indices = torch.tensor([slice_index])
        self._plan: RayPlan | None = None
        self._cast_cache: dict[tuple, Tensor] = {}
        self._built: bool | None = False  # None while building

    # ------------------------------------------------------------------ construction
    def build(self) -> Renderer:
        """Build the plan (or ``grid_sample``'s grid) now; returns ``self``.

        Construction checks the arguments only. The plan, which takes seconds for large or
        oblique rigs, is built on first use: rendering, :meth:`matrix`, :attr:`path`, moving
        the renderer (``.to(device)``), reading its buffers, or any attribute of the plan. A
        configuration refused for another reason (too few images, say) is then refused
        before any plan is built.
        """
        if self.__dict__["_built"]:
            return self
        with _BUILD_LOCK:
            if self.__dict__["_built"] is False:
                self.__dict__["_built"] = None
                try:
                    if self.backend == "plan":
                        self._setup_plan()
                    else:
                        self._setup_grid()
                except BaseException:
                    self.__dict__["_built"] = False
                    raise
                self.__dict__["_built"] = True
        return self

    #: What :meth:`build` makes (buffers and plain attributes): looked up before the build,
    #: each builds the renderer. Any other name that is missing stays an AttributeError, so
    #: that probing (``hasattr``, Hydra's ``instantiate``) builds nothing.
    BUILT_ATTRIBUTES = frozenset(
        {
            "_all_valid", "_grid", "_index", "_n_samples", "_pixel_valid", "_row_index",
            "_row_resample", "_row_weight", "_rows", "_rows_transpose", "_sample_valid",
            "_sample_weight", "_shape", "_table_index", "_table_pairs", "_table_untranspose",
            "_tap_weight", "slab_plan",
        }
    )  # fmt: skip

    def __getattr__(self, name: str):
        # nn.Module finds the registered buffers here, so this runs for each of them too.
        try:
            return super().__getattr__(name)
        except AttributeError:
            if name not in Renderer.BUILT_ATTRIBUTES or self.__dict__.get("_built", True):
                raise
            self.build()  # waits while another thread builds; returns at once in the builder
            if not self.__dict__["_built"]:
                raise
        return getattr(self, name)

    def _apply(self, fn, recurse: bool = True):
        self.build()  # so that .to(), .cuda(), .double() move the plan's buffers too
        return super()._apply(fn, recurse)

    def named_buffers(self, *args, **kwargs):
        self.build()
        return super().named_buffers(*args, **kwargs)

    @property
    def is_linear(self) -> bool:
        """True for the methods with a matrix (all but MIP and MinIP)."""
        return self.rendering_method.is_linear

    @property
    def views_per_camera(self) -> int:
        """Images per camera: D for ``"volume"`` (one per slice), else 1."""
        return self.rig.volume_shape[0] if self.rendering_method.all_slices else 1

    @property
    def views_identical(self) -> bool:
        """All views are equal pixel for pixel: two or more cameras at β = 0 (Ω3) see the cube
        along the same rays, and a method that reduces each ray renders them alike.

        Exactly ``n_cameras >= 2``, ``β == 0`` and a method that walks its rays (not
        ``slice``/``volume``, which are never declared identical). An observer may then
        accumulate the moments of one view only.
        """
        rig = self.rig
        return (
            rig.n_cameras >= 2 and float(rig.beta) == 0.0 and not self.rendering_method.reads_slices
        )

    @property
    def selects_voxels(self) -> bool:
        """Each pixel reads one voxel with weight 1 (``slice`` and ``volume``, read at the
        voxel containing the point: interpolation ``"exact"`` or ``"nearest"``), so iid voxels
        give identically distributed pixels, independent wherever distinct pixels read
        distinct voxels (a pixel whose point lies outside the cube is :data:`BACKGROUND`).
        False with ``"trilinear"``, whose points mix up to eight voxels."""
        return self.rendering_method.reads_slices and self.interpolation != "trilinear"

    @property
    def views_are_slices(self) -> bool:
        """The views are the volume's slices, D per camera (``volume``): what the volumetric
        CHOs (Platiša) and a 3-D region of interest read."""
        return self.rendering_method.all_slices

    def output_shape(self, volume_shape: tuple[int, int, int]) -> tuple[int, int, int]:
        """``(views, H′, W′)`` for volumes of shape ``(D, H, W)`` (must be the rig's)."""
        if tuple(volume_shape) != self.rig.volume_shape:
            raise ValueError(
                f"volume_shape must be the rig's (D, H, W) = {self.rig.volume_shape}, "
                f"got {tuple(volume_shape)}"
            )
        return (self.rig.n_cameras * self.views_per_camera, *self.rig.image_shape)

    def ray_plan(self) -> RayPlan:
        """The float64 CPU plan of this renderer (built on first use for ``grid_sample``)."""
        if self._plan is None:
            depth = self._depth_indices
            if depth is not None:
                kind = "depth"
                samples = 1
                build = partial(build_depth_plan, self.rig, depth, interpolation=self.interpolation)
            else:
                kind = "rays"
                samples = self.samples_per_voxel
                build = partial(
                    build_plan,
                    self.rig,
                    interpolation=self.interpolation,
                    samples_per_voxel=samples,
                )
            self._plan = cached_plan(
                build,
                self._plan_cache,
                self.rig,
                kind=kind,
                interpolation=self.interpolation,
                samples_per_voxel=samples,
                depth_indices=depth,
            )
        return self._plan

    def _plan_weights(self, plan: RayPlan) -> Tensor:
        """Linear weights per tap, float64 ``(R, L, T)``: reduction × interpolation."""
        width = plan.length.shape[1]
        order = torch.arange(width).expand_as(plan.length)
        valid = order < plan.count[:, None]
        w = ray_weights(
            self.method,
            valid,
            order,
            plan.length,
            opacity=self._opacity,
            normalize=self.normalize,
        )
        return w[..., None] * plan.weight

    def _setup_plan(self) -> None:
        plan = self.ray_plan()
        n_rays, width, taps = plan.index.shape
        self._shape = (n_rays, width, taps)
        if self.is_linear:
            # One weight per distinct voxel of each ray: the row of A (trilinear samples share
            # corners, so this is several times shorter than samples × taps).
            source = plan.index.reshape(n_rays, width * taps)
            index, w = coalesce_rows(source, self._plan_weights(plan).reshape(n_rays, -1))
            self._shape = (n_rays, 1, index.shape[1])
            self.register_buffer("_index", index, False)
            self.register_buffer("_tap_weight", w, False)
        elif taps == 1:
            self.register_buffer("_index", plan.index.reshape(-1), False)
            self.register_buffer("_tap_weight", None, False)
        else:
            self.register_buffer("_index", plan.index.reshape(n_rays * width, taps), False)
            w = plan.weight.reshape(n_rays * width, taps)
            self.register_buffer("_tap_weight", w, False)
        self._rows = plan.mode == "rows"
        self._row_resample = False
        if self._rows:
            self._row_resample = plan.row_index.shape[1] > 1
            self.register_buffer("_row_index", plan.row_index.reshape(-1), False)
            self.register_buffer("_row_weight", plan.row_weight, False)
        # The (z, x) row tables are made by one gather per z-plane that transposes it and picks
        # the image rows: element x·H′ + j of a transposed plane is element row_index[j]·W + x
        # of the plane. A gather transposes a 32² plane about twice as fast as a strided copy
        # on CPU. Image rows that interpolate between voxel rows are resampled first instead.
        transpose = None
        if self._rows and not self._row_resample:
            w = self.rig.volume_shape[2]
            rows = plan.row_index[:, 0]
            transpose = (rows[None, :] * w + torch.arange(w)[:, None]).reshape(-1)
        self.register_buffer("_rows_transpose", transpose, False)
        self._setup_table(plan)
        valid = plan.pixel_valid()
        self._all_valid = bool(valid.all())
        self.register_buffer("_pixel_valid", valid, False)

    def _setup_table(self, plan: RayPlan) -> None:
        """The taps and the two transpositions of the table paths (``rows_slabs``,
        ``rows_voxels``; see :meth:`_table_chunks`) where they apply, and which of them.

        The table of a volume has the D·W (z, x) rows of H′ image-row values, then for slabs
        the D·W pairwise extrema of x-neighbours (:class:`~torchstereo.render.plan.SlabPlan`).
        ``"auto"`` counts the rows a volume reads: one per tap of each ray, plus the D·(W − 1)
        pairs computed for slabs (a pair costs about what a gathered row does: each moves
        three rows of H′ values through the cache).
        """
        extremum = self.rendering_method.extremum
        self.slab_plan: SlabPlan | None = None
        self._table_pairs = False
        index = None
        if (
            self.mip_taps != "plan"
            and self._rows
            and self.interpolation == "exact"
            and extremum is not None
        ):
            index = plan.index[..., 0]
            if self.mip_taps != "voxels" and extremum.pairwise is not None:
                self.slab_plan = build_slab_plan(plan)
            if self.slab_plan is not None:
                d, _, w = self.rig.volume_shape
                slab_rows = self.slab_plan.index.numel() + d * (w - 1)
                if self.mip_taps == "slabs" or slab_rows < index.numel():
                    index, self._table_pairs = self.slab_plan.index, True
        if index is None:
            for name in ("_table_index", "_table_untranspose"):
                self.register_buffer(name, None, False)
            return
        hp, wp = self.rig.image_shape
        # Table row (z, x) holds the image rows j of voxel column (z, row_index[j], x), made by
        # the transposing gather ``_rows_transpose``; rays go back into image rows by another.
        untranspose = (torch.arange(wp)[None, :] * hp + torch.arange(hp)[:, None]).reshape(-1)
        self.register_buffer("_table_index", index.contiguous(), False)
        self.register_buffer("_table_untranspose", untranspose, False)

    def _setup_grid(self) -> None:
        rig = self.rig
        rotations, _ = unique_rotations(rig)
        if self._depth_indices is not None:
            depths = self._depth_indices.to(torch.float64) + 0.5 - rig.volume_shape[0] / 2.0
            q = rig.camera_depth_points(depths)  # (K, H', W', 3) camera frame
            points = torch.einsum("uab,khwb->ukhwa", rotations, q)
        else:
            t = sample_parameters(rig, self.samples_per_voxel)
            o_cam, w_cam = rig.camera_origins(), rig.camera_directions()
            q = o_cam[None] + t[:, None, None, None] * w_cam[None]  # (S, H', W', 3)
            points = torch.einsum("uab,shwb->ushwa", rotations, q)
        n_unique, n_samples = points.shape[:2]
        valid = inside(voxel_coordinates(points, rig.volume_shape), rig.volume_shape)
        d, h, w = rig.volume_shape
        scale = torch.tensor([2.0 / w, 2.0 / h, 2.0 / d], dtype=torch.float64)
        grid = (points * scale).reshape(1, n_unique * n_samples, *rig.image_shape, 3)
        self.register_buffer("_grid", grid, False)
        self.register_buffer("_sample_valid", valid, False)
        self._n_samples = n_samples
        if self.is_linear and self._depth_indices is None:
            order = torch.cumsum(valid.to(torch.long), dim=1) - 1
            length = torch.full(valid.shape, 1.0 / self.samples_per_voxel, dtype=torch.float64)
            wts = ray_weights(
                self.method,
                valid.permute(0, 2, 3, 1).reshape(-1, n_samples),
                order.permute(0, 2, 3, 1).reshape(-1, n_samples),
                length.permute(0, 2, 3, 1).reshape(-1, n_samples),
                opacity=self._opacity,
                normalize=self.normalize,
            )
            wts = wts.view(n_unique, *rig.image_shape, n_samples).permute(0, 3, 1, 2)
            self.register_buffer("_sample_weight", wts.contiguous(), False)
        else:
            self.register_buffer("_sample_weight", None, False)
        pixel_valid = valid.any(dim=1) if self._depth_indices is None else valid
        self._all_valid = bool(pixel_valid.all())
        self.register_buffer("_pixel_valid", pixel_valid, False)

    def extra_repr(self) -> str:
        return (
            f"rig={self.rig}, method={self.method!r}, alpha={self.alpha:g}, "
            f"backend={self.backend!r}, interpolation={self.interpolation!r}, "
            f"samples_per_voxel={self.samples_per_voxel}, slice_index={self.slice_index}"
        )

    # ------------------------------------------------------------------ rendering
    def _cached(self, key: tuple, build, *, keep: int = 1):
        """``build()`` once per ``key``, kept in ``_cast_cache`` with at most ``keep`` entries
        of its kind (``key[0]``). The dict is replaced whole and the value returned is the one
        built here, so threads rendering parts of a batch at once (the run loop) never see a
        half-updated cache."""
        value = self._cast_cache.get(key)
        if value is None:
            value = build()
            same_kind = (
                [k for k in self._cast_cache if k[0] == key[0]][-(keep - 1) :] if keep > 1 else []
            )
            kept = {k: v for k, v in self._cast_cache.items() if k[0] != key[0] or k in same_kind}
            self._cast_cache = {**kept, key: value}
        return value

    def _cast(self, name: str, dtype: torch.dtype) -> Tensor:
        """Buffer ``name`` (kept in float64) in the data dtype, converted once per device."""
        t = getattr(self, name)
        if t.dtype == dtype:
            return t
        return self._cached((name, dtype, t.device, t.data_ptr()), lambda: t.to(dtype))

    def _grid_for(self, dtype: torch.dtype) -> Tensor:
        """The sampling grid in ``dtype``. For ``"nearest"`` it is nudged by ε = 16·eps·max(D,
        H, W) voxels towards +x, +y, +z: ``grid_sample`` rounds half to even, and the nudge makes
        points lying exactly on a voxel face (pixel ratios such as 0.5 or 1.5) read the voxel on
        the positive side, as the plan's half-open voxels do."""

        def build() -> Tensor:
            grid = self._grid
            if self.interpolation == "nearest":
                d, h, w = self.rig.volume_shape
                eps = 16.0 * torch.finfo(dtype).eps * max(d, h, w)
                step = torch.tensor([2.0 / w, 2.0 / h, 2.0 / d], dtype=grid.dtype)
                grid = grid + eps * step.to(grid.device)
            return grid.to(dtype)

        return self._cached(("_grid", dtype, self._grid.device, self._grid.data_ptr()), build)

    def _check(self, volumes: Tensor) -> Tensor:
        if isinstance(volumes, np.ndarray):  # NumPy is taken as the tensor it holds
            volumes = torch.from_numpy(volumes)
        if not isinstance(volumes, Tensor):
            raise ValueError(
                f"volumes must be a torch.Tensor or a NumPy array, got {type(volumes).__name__}"
            )
        if volumes.ndim != 4 or tuple(volumes.shape[1:]) != self.rig.volume_shape:
            raise ValueError(
                "volumes must have shape (B, D, H, W) with (D, H, W) = "
                f"{self.rig.volume_shape}, got {tuple(volumes.shape)}"
            )
        if volumes.device != self._pixel_valid.device:
            raise ValueError(
                f"volumes are on {volumes.device} but the renderer is on "
                f"{self._pixel_valid.device}: call renderer.to(device)"
            )
        if not volumes.is_floating_point():
            volumes = volumes.to(torch.float32)
        return volumes.contiguous()

    @property
    def path(self) -> str:
        """How a batch is rendered: ``"grid_sample"``, or the plan backend's gather
        (``"rows_slabs"``, ``"rows_voxels"``: :meth:`_table_chunks`; the others:
        :meth:`_render_plan`)."""
        return self._path() if self.backend == "plan" else "grid_sample"

    def _path(self) -> str:
        """Which gather the plan backend uses (see :meth:`_render_plan`)."""
        if self._depth_indices is not None:
            return "points"
        if self._table_index is not None:
            return "rows_slabs" if self._table_pairs else "rows_voxels"
        pick = not self.is_linear and self._tap_weight is None
        if not self._rows:
            return "rays_pick" if pick else "rays"
        return "rows_pick" if pick else "rows_bag"

    def chunk_size(self, batch: int, device: torch.device) -> int:
        """Volumes per chunk: the working set of one chunk stays within the budget (cache-sized
        on CPU, where the gathers are memory-bound; large on CUDA)."""
        rig = self.rig
        d, h, w = rig.volume_shape
        hp, wp = rig.image_shape
        if self.backend == "grid_sample":
            key, per_volume = "grid_sample", 8 * self._grid.shape[1] * hp * wp
        else:
            n_rays, width, taps = self._shape
            path = self._path()
            if path == "points":
                key, per_volume = "bag", 4 * d * h * w + 4 * n_rays * taps
            elif path == "rays_pick":
                key, per_volume = "gather", 4 * (d * h * w + n_rays * width)
            elif path == "rays":
                # The voxel-major table has rows of c values: a wider chunk gathers longer rows.
                key = "rays_bag" if self.is_linear else "rays_interp"
                per_volume = 4 * d * h * w + 4 * n_rays * (1 if self.is_linear else width)
            elif path == "rows_pick":
                key, per_volume = "gather", 4 * hp * (d * w + n_rays * width)
            elif path in ("rows_slabs", "rows_voxels"):
                # The table (voxels, and pairs), the gathered taps, the reduced rays.
                halves = 2 if self._table_pairs else 1
                table_taps = self._table_index.shape[1]
                key = "table"
                per_volume = 4 * hp * (halves * d * w + n_rays * (table_taps + 1))
            else:
                # Table copy and output rows; the expanded bag index and weights of the chunk
                # (cached) stream through once, and count only against the large CUDA budget.
                key = "bag" if self.is_linear else "gather"
                bags = n_rays if self.is_linear else n_rays * width
                per_volume = 4 * hp * (d * w + bags)
                if device.type == "cuda":
                    per_volume += 12 * bags * self._index.shape[1]
        if self.chunk_bytes is not None:
            budget = self.chunk_bytes
        elif device.type == "cuda":
            budget = _CUDA_CHUNK_BYTES
        else:
            budget = _CPU_CHUNK_BYTES[key]
        return int(max(1, min(batch, budget // max(per_volume, 1))))

    # ------------------------------------------------------------------ profiling hook
    @property
    def table(self) -> TableLayout | None:
        """The row table of the exact MIP/MinIP paths (``rows_voxels``, ``rows_slabs``), for
        benchmarks that time or fuse its steps; ``None`` on every other path."""
        if self.backend != "plan" or getattr(self, "_table_index", None) is None:
            return None
        return TableLayout(
            index=self._table_index,
            rows_transpose=self._rows_transpose,
            untranspose=self._table_untranspose,
            pairs=self._table_pairs,
            views=self._n_unique,
        )

    def profile_steps(self, chunk: Tensor) -> tuple[dict[str, Callable[[], None]], Tensor]:
        """A profiling hook of the table path: the steps that render ``chunk`` (at most
        :meth:`chunk_size` volumes ``(c, D, H, W)``), by name and in order (``transpose``,
        ``pairwise`` for slabs, ``gather``, ``reduce``, ``untranspose``), each a call without
        arguments, and the ``(c, views, H′, W′)`` images the last one writes. Running them in
        order renders the chunk as :meth:`forward` does."""
        if self.table is None:
            raise ValueError(f"path {self.path} has no table steps (exact MIP/MinIP only)")
        c = chunk.shape[0]
        hp, wp = self.rig.image_shape
        images = chunk.new_empty(c, self._n_unique, hp, wp)
        steps = self._table_steps(chunk, images, c, self._table_workspace(c, chunk))
        return {name: (lambda run=run: run(0)) for name, run in steps.items()}, images

    def _reduce_along(self, samples: Tensor, dim: int) -> Tensor:
        """The non-linear reduction x of the samples along each ray (the method's extremum)."""
        return self.rendering_method.extremum.reduce(samples, dim=dim)

    def _expanded(self, n_volumes: int, stride: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """Bag indices and weights of ``n_volumes`` volumes stacked in one table of ``stride``
        rows each (volume b's rows start at b·stride); cached per chunk size."""
        weight = self._cast("_tap_weight", dtype)

        def build() -> tuple[Tensor, Tensor]:
            bags, taps = self._index.shape
            offset = torch.arange(n_volumes, device=self._index.device) * stride
            index = (self._index[None] + offset.view(-1, 1, 1)).reshape(n_volumes * bags, taps)
            weights = weight.expand(n_volumes, bags, taps).reshape(n_volumes * bags, taps)
            return index, weights.contiguous()

        key = ("_expanded", n_volumes, dtype, weight.device, weight.data_ptr())
        return self._cached(key, build, keep=2)

    def _render_plan(self, xb: Tensor) -> Tensor:
        """One chunk ``(c, D, H, W)`` → ``(c, views, H′, W′)`` with the precomputed plan.

        - ``rows_pick`` (MIP/MinIP, one tap per sample, Ω4 = y): per volume, the rows of H′
          values at each (z, x) are gathered by ``index_select`` and reduced with ``amax``;
        - ``rows_bag`` (linear methods or trilinear MIP/MinIP, Ω4 = y): ``embedding_bag`` over a
          table of (volume, z, x) rows of H′ values, with weights (linear: reduction ×
          interpolation per ray; otherwise interpolation per sample, then ``amax``);
        - ``rays`` (any other rig): the same over whole 3D rays, with a voxel-major table;
        - ``points`` (``slice``/``volume``): one gathered point per pixel.
        """
        c, d, h, w = xb.shape
        hp, wp = self.rig.image_shape
        views = self._n_unique * self.views_per_camera
        n_rays, width, taps = self._shape
        path = self._path()
        if path in ("rows_slabs", "rows_voxels"):
            path = "rows_pick"  # the same pixels, differentiable (see :meth:`forward`)
        if path == "points":
            x = xb.reshape(c, d * h * w)
            if taps == 1:
                return x.index_select(1, self._index.reshape(-1)).view(c, views, hp, wp)
            samples = x.index_select(1, self._index.reshape(-1)).view(c, n_rays, taps)
            weight = self._cast("_tap_weight", x.dtype)
            return (samples * weight).sum(dim=-1).view(c, views, hp, wp)
        if path == "rays_pick":
            samples = xb.reshape(c, d * h * w).index_select(1, self._index)
            return self._reduce_along(samples.view(c, n_rays, width), dim=2).view(c, views, hp, wp)
        if path == "rays":
            x = xb.reshape(c, d * h * w).t().contiguous()  # (M, c): voxel-major
            weight = self._cast("_tap_weight", x.dtype)
            y = F.embedding_bag(self._index, x, per_sample_weights=weight, mode="sum")
            if not self.is_linear:
                y = self._reduce_along(y.view(n_rays, width, c), dim=1)
            return y.t().reshape(c, views, hp, wp)
        # Per volume, a table of (z, x) rows holding the H′ image-row values of that column.
        if self._row_resample:
            ty = self._row_weight.shape[1]
            xb = xb.index_select(2, self._row_index).view(c, d, hp, ty, w)
            xb = (xb * self._cast("_row_weight", xb.dtype).view(1, 1, hp, ty, 1)).sum(dim=3)
            x = xb.transpose(2, 3).reshape(c, d * w, hp)
        else:
            x = xb.reshape(c * d, h * w).index_select(1, self._rows_transpose).view(c, d * w, hp)
        if path == "rows_pick":
            samples = x.index_select(1, self._index).view(c, n_rays, width, hp)
            y = self._reduce_along(samples, dim=2)
        else:
            index, weight = self._expanded(c, d * w, x.dtype)
            y = F.embedding_bag(index, x.view(c * d * w, hp), per_sample_weights=weight, mode="sum")
            if not self.is_linear:
                y = self._reduce_along(y.view(c, n_rays, width, hp), dim=2)
        return y.view(c, views, wp, hp).transpose(2, 3)

    def _table_rows(self, step: int) -> Tensor:
        """Rows of the chunk table ``(halves, step, D·W)`` (each volume's voxels, then its
        pairs) read by the taps of ``step`` volumes, volume-major; cached per chunk size."""
        index = self._table_index

        def build() -> Tensor:
            d, _, w = self.rig.volume_shape
            half, row = index // (d * w), index % (d * w)
            volume = torch.arange(step, device=index.device).view(step, 1, 1)
            return ((half[None] * step + volume) * (d * w) + row[None]).reshape(-1)

        return self._cached(("_table_rows", step, index.device), build, keep=2)

    def _table_workspace(self, step: int, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Buffers of one chunk of ``step`` volumes, reused by every chunk of a batch: the
        table ``(halves, step, D, W, H′)``, the gathered taps and the reduced rays."""
        d, _, w = self.rig.volume_shape
        hp = self.rig.image_shape[0]
        n_rays, taps = self._table_index.shape
        table = like.new_empty(2 if self._table_pairs else 1, step, d, w, hp)
        return table, like.new_empty(step * n_rays * taps, hp), like.new_empty(step, n_rays, hp)

    def _table_chunks(
        self, x: Tensor, out: Tensor, step: int, work: tuple[Tensor, Tensor, Tensor]
    ) -> Callable[[int], None]:
        """``render(first)``: volumes ``first : first + step`` of ``x`` ``(B, D, H, W)`` into
        ``out`` ``(B, views, H′, W′)`` from the table, for chunks of ``step`` volumes (at most
        the workspace's): the steps of :meth:`_table_steps` in order."""
        steps = tuple(self._table_steps(x, out, step, work).values())

        def render(first: int) -> None:
            for run in steps:
                run(first)

        return render

    def _table_steps(
        self, x: Tensor, out: Tensor, step: int, work: tuple[Tensor, Tensor, Tensor]
    ) -> dict[str, Callable[[int], None]]:
        """The steps of one chunk of the table path by name, in order, each ``run(first)``.

        Per volume: the (z, x) rows of H′ image-row values (``transpose``: one gather
        transposes each z-plane and picks the image rows), for slabs the pairwise extrema of
        x-neighbours beside them (``pairwise``), then each ray's taps gathered (``gather``) and
        reduced (``reduce``, Eq. 14), and the rays transposed back into image rows
        (``untranspose``). Every view of ``work`` is made here once, so that a step is one
        kernel call: made per chunk, the views, buffer look-ups and cache key cost a third of
        the kernels' time at 32³ (docs/RESULTS.md, "Measurements behind the code's choices").
        """
        b, d, h, w = x.shape
        hp, wp = self.rig.image_shape
        table, samples, reduced = work
        extremum = self.rendering_method.extremum
        n_rays, taps = self._table_index.shape
        views = self._n_unique
        planes = table[0, :step].view(step * d, w * hp)
        voxels = table[0, :step]
        rows = self._table_rows(table.shape[1])[: step * n_rays * taps]
        picked = samples[: step * n_rays * taps]
        rows_of_table = table.view(-1, hp)
        per_ray = picked.view(step, n_rays, taps, hp)
        rays_out = reduced[:step]
        rays = rays_out.view(step * views, wp * hp)
        transpose, untranspose = self._rows_transpose, self._table_untranspose
        source = x.reshape(b * d, h * w)
        images = out.view(b * views, hp * wp)
        select, reduce = torch.index_select, extremum.reduce
        steps = {
            "transpose": lambda first: select(
                source[first * d : (first + step) * d], 1, transpose, out=planes
            )
        }
        if self._table_pairs:
            pair_out = table[1, :step, :, :-1]
            steps["pairwise"] = lambda first: extremum.pairwise(
                voxels[:, :, :-1], voxels[:, :, 1:], out=pair_out
            )
        steps["gather"] = lambda first: select(rows_of_table, 0, rows, out=picked)
        steps["reduce"] = lambda first: reduce(per_ray, dim=2, out=rays_out)
        steps["untranspose"] = lambda first: select(
            rays, 1, untranspose, out=images[first * views : (first + step) * views]
        )
        return steps

    def _render_grid(self, xb: Tensor) -> Tensor:
        c = xb.shape[0]
        hp, wp = self.rig.image_shape
        mode = "nearest" if self.interpolation == "nearest" else "bilinear"
        s = F.grid_sample(
            xb.unsqueeze(0),
            self._grid_for(xb.dtype),
            mode=mode,
            padding_mode="border",
            align_corners=False,
        )
        if self._depth_indices is not None:
            return s.view(c, -1, hp, wp)
        s = s.view(c, self._n_unique, self._n_samples, hp, wp)
        if self.is_linear:
            return (s * self._cast("_sample_weight", s.dtype)).sum(dim=2)
        extremum = self.rendering_method.extremum
        s = s.masked_fill(~self._sample_valid, extremum.loses)
        return extremum.reduce(s, dim=2)

    def forward(self, volumes: Tensor) -> Tensor:
        """Render ``(B, D, H, W)`` volumes to ``(B, views, H′, W′)`` images (input dtype,
        float32 for non-float input)."""
        x = self._check(volumes)
        batch = x.shape[0]
        hp, wp = self.rig.image_shape
        per_camera = self.views_per_camera
        out = x.new_empty(batch, self._n_unique * per_camera, hp, wp)
        step = self.chunk_size(batch, x.device)
        # The table paths write into buffers (out=), which autograd does not follow.
        table = self.backend == "plan" and self._table_index is not None
        if table and not (x.requires_grad and torch.is_grad_enabled()):
            work = self._table_workspace(step, x)
            full = batch - batch % step
            render_chunk = self._table_chunks(x, out, step, work)
            for b0 in range(0, full, step):
                render_chunk(b0)
            if full < batch:
                self._table_chunks(x, out, batch - full, work)(full)
        else:
            render = self._render_plan if self.backend == "plan" else self._render_grid
            for b0 in range(0, batch, step):
                out[b0 : b0 + step] = render(x[b0 : b0 + step])
        if not self._all_valid:
            mask = self._pixel_valid.reshape(1, -1, hp, wp)
            out = out.masked_fill(~mask, BACKGROUND)
        if self._n_unique < self.rig.n_cameras:
            out = out.view(batch, self._n_unique, per_camera, hp, wp)
            out = out.index_select(1, self._camera_map).reshape(batch, -1, hp, wp)
        return out

    # ------------------------------------------------------------------ linear operator
    def matrix(self) -> Tensor:
        """The sparse matrix A of a linear renderer, float64 COO ``(views·H′·W′, D·H·W)``.

        Rows: view-major, then image row, then column (the order of ``forward(...).flatten(1)``);
        columns: flat voxel index in raveled (z, y, x) order. ``renderer(g).flatten(1)`` equals
        ``(A @ g.flatten(1).T).T`` up to float rounding. For ``grid_sample`` it is the matrix of
        the same samples and weights built by the plan (exactly its operator, up to rounding).
        """
        if not self.is_linear:
            raise ValueError(
                f"method={self.method!r} is not linear: matrix() exists for {LINEAR_METHODS}"
            )
        plan = self.ray_plan()
        d, h, w = self.rig.volume_shape
        hp, wp = self.rig.image_shape
        values = self._plan_weights(plan)  # (R, L, T)
        index = plan.index
        per_camera = self.views_per_camera
        n_unique = self._n_unique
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
            self._camera_map.cpu()[:, None] * per_camera + torch.arange(per_camera)[None, :]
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

    def adjoint(self, images: Tensor) -> Tensor:
        """Aᵀ of a linear renderer: ``(B, views, H′, W′)`` images → ``(B, D, H, W)`` volumes.

        Uses :meth:`matrix` (built once, kept on the images' device, float64 like it), so that
        ⟨S g, y⟩ = ⟨g, Sᵀ y⟩ checks the fast forward paths against the explicit matrix.
        """
        expected = self.output_shape(self.rig.volume_shape)
        if not isinstance(images, Tensor) or images.ndim != 4 or images.shape[1:] != expected:
            got = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
            shape = ", ".join(map(str, expected))
            raise ValueError(f"images must have shape (B, {shape}), got {got}")
        matrix = self._cached(("_matrix", images.device), lambda: self.matrix().to(images.device))
        flat = images.reshape(images.shape[0], -1).to(torch.float64)
        out = torch.sparse.mm(matrix.t(), flat.t()).t()
        return out.reshape(images.shape[0], *self.rig.volume_shape).to(images.dtype)

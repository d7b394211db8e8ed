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

Backends (same interface, same sample positions), each rendered by one private kernel that
the renderer chooses once, when it is built (:meth:`Renderer.build`):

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

import numpy as np
import torch
from torch import Tensor, nn

import torchstereo.render._kernels as _kernels
from torchstereo.render._kernels import TableLayout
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
    unique_rotations,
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

#: Held while a renderer builds its kernel (:meth:`Renderer.build`), so that threads
#: rendering with one renderer never build it twice.
_BUILD_LOCK = threading.RLock()


def _names(has: Callable[[RenderingMethod], bool]) -> str:
    """The methods with a property, quoted and joined with " or " (for error messages)."""
    return " or ".join(repr(name) for name, m in RENDERING_METHODS.items() if has(m))


def _checked_interpolation(backend: str, interpolation: str | None) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if interpolation is None:
        interpolation = "exact" if backend == "plan" else "trilinear"
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    if backend == "grid_sample" and interpolation == "exact":
        raise ValueError(
            "interpolation='exact' (voxel traversal) needs backend='plan'; "
            "grid_sample takes 'nearest' or 'trilinear'"
        )
    return interpolation


def _checked_alpha(alpha: float) -> float:
    try:
        alpha = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(f"alpha must be in (0, 1], got {alpha!r}") from None
    if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ValueError(f"alpha must be in (0, 1], got {alpha!r}")
    return alpha


def _checked_slice(entry: RenderingMethod, slice_index: int | None, depth: int) -> int | None:
    """``slice_index`` checked, the middle slice D // 2 by default for ``slice``."""
    if slice_index is None:
        return depth // 2 if entry.reads_one_slice else None
    if not entry.reads_one_slice:
        raise ValueError(
            f"slice_index applies only to method={_names(lambda m: m.reads_one_slice)}, "
            f"got method={entry.name!r}"
        )
    if as_int(slice_index) is None or not 0 <= as_int(slice_index) < depth:
        raise ValueError(f"slice_index must be an int in [0, {depth}), got {slice_index!r}")
    return as_int(slice_index)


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
        interpolation = _checked_interpolation(backend, interpolation)
        alpha = _checked_alpha(alpha)
        if as_int(samples_per_voxel) is None or as_int(samples_per_voxel) < 1:
            raise ValueError(f"samples_per_voxel must be an int >= 1, got {samples_per_voxel!r}")
        depth = rig.volume_shape[0]
        slice_index = _checked_slice(entry, slice_index, depth)
        if normalize and not entry.normalizable:
            raise ValueError(
                f"normalize applies only to method={_names(lambda m: m.normalizable)}, "
                f"got {method!r}"
            )
        if chunk_bytes is not None and (as_int(chunk_bytes) is None or as_int(chunk_bytes) < 1):
            raise ValueError(f"chunk_bytes must be a positive int, got {chunk_bytes!r}")
        if mip_taps not in MIP_TAPS:
            raise ValueError(f"mip_taps must be one of {MIP_TAPS}, got {mip_taps!r}")
        self._plan_cache = resolve_cache_dir(plan_cache)
        self.rig, self.method, self.rendering_method = rig, method, entry
        self.alpha, self.backend, self.interpolation = alpha, backend, interpolation
        self.samples_per_voxel = as_int(samples_per_voxel)
        self.slice_index, self.normalize = slice_index, bool(normalize)
        self.chunk_bytes = None if chunk_bytes is None else as_int(chunk_bytes)
        self.mip_taps = mip_taps
        sampled = interpolation != "exact" and not entry.reads_slices
        depth_indices = None
        if entry.reads_slices:
            depth_indices = torch.arange(depth) if entry.all_slices else torch.tensor([slice_index])
        self._spec = _kernels.KernelSpec(
            rig=rig,
            method=entry,
            backend=backend,
            interpolation=interpolation,
            samples_per_voxel=self.samples_per_voxel,
            opacity=sample_opacity(alpha, self.samples_per_voxel) if sampled else alpha,
            normalize=self.normalize,
            depth_indices=depth_indices,
            camera_map=unique_rotations(rig)[1],
            chunk_bytes=self.chunk_bytes,
            mip_taps=mip_taps,
        )
        self._plan: RayPlan | None = None
        self._matrices = _kernels.Cache()
        self.add_module("_kernel", None)

    # ------------------------------------------------------------------ construction
    def build(self) -> Renderer:
        """Build the kernel now (the plan, or ``grid_sample``'s grid); returns ``self``.

        Construction checks the arguments only. The kernel, whose plan takes seconds for large
        or oblique rigs, is built on first use: rendering, :attr:`path`, :attr:`table`,
        :meth:`chunk_size`, moving the renderer (``.to(device)``) or reading its buffers. A
        configuration refused for another reason (too few images, say) is then refused
        before any plan is built. A build that fails is tried again on the next use.
        """
        if self._modules["_kernel"] is None:
            with _BUILD_LOCK:
                if self._modules["_kernel"] is None:
                    self._kernel = _kernels.make_kernel(self._spec, self.ray_plan)
        return self

    def _built(self) -> _kernels._Kernel:
        kernel = self._modules["_kernel"]
        return kernel if kernel is not None else self.build()._modules["_kernel"]

    def _apply(self, fn, recurse: bool = True):
        self.build()  # so that .to(), .cuda(), .double() move the kernel's buffers too
        return super()._apply(fn, recurse)

    def named_buffers(self, *args, **kwargs):
        self.build()
        return super().named_buffers(*args, **kwargs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.extra_repr()})"

    def extra_repr(self) -> str:
        return (
            f"rig={self.rig}, method={self.method!r}, alpha={self.alpha:g}, "
            f"backend={self.backend!r}, interpolation={self.interpolation!r}, "
            f"samples_per_voxel={self.samples_per_voxel}, slice_index={self.slice_index}"
        )

    # ------------------------------------------------------------------ what it renders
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
            depth = self._spec.depth_indices
            if depth is not None:
                kind, samples = "depth", 1
                build = partial(build_depth_plan, self.rig, depth, interpolation=self.interpolation)
            else:
                kind, samples = "rays", self.samples_per_voxel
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

    # ------------------------------------------------------------------ rendering
    def forward(self, volumes: Tensor) -> Tensor:
        """Render ``(B, D, H, W)`` volumes to ``(B, views, H′, W′)`` images (input dtype,
        float32 for non-float input)."""
        kernel = self._built()
        return kernel.render(self._check(volumes, kernel.device))

    def _check(self, volumes: Tensor, device: torch.device) -> Tensor:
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
        if volumes.device != device:
            raise ValueError(
                f"volumes are on {volumes.device} but the renderer is on {device}: "
                "call renderer.to(device)"
            )
        if not volumes.is_floating_point():
            volumes = volumes.to(torch.float32)
        return volumes.contiguous()

    @property
    def path(self) -> str:
        """How a batch is rendered: ``"grid_sample"``, or the plan backend's gather: the row
        table of exact MIP/MinIP (``"rows_slabs"``, ``"rows_voxels"``), else ``"points"``
        (``slice``/``volume``), ``"rows_pick"``/``"rows_bag"`` (Ω4 = y, orthographic) or
        ``"rays_pick"``/``"rays"`` (any other rig)."""
        return self._built().path

    def chunk_size(self, batch: int, device: torch.device) -> int:
        """Volumes per chunk: the working set of one chunk stays within the budget (cache-sized
        on CPU, where the gathers are memory-bound; large on CUDA)."""
        return self._built().chunk_size(batch, device)

    # ------------------------------------------------------------------ profiling hook
    @property
    def table(self) -> TableLayout | None:
        """The row table of the exact MIP/MinIP paths (``rows_voxels``, ``rows_slabs``), for
        benchmarks that time or fuse its steps; ``None`` on every other path."""
        return self._built().table

    @property
    def slab_plan(self) -> SlabPlan | None:
        """The slabs of the row table (exact MIP/MinIP, |tan(β/2)| ≤ 1, ``mip_taps`` other than
        ``"voxels"``), whether or not ``"auto"`` chose them; else None."""
        return self._built().slab_plan

    def profile_steps(self, chunk: Tensor) -> tuple[dict[str, Callable[[], None]], Tensor]:
        """A profiling hook of the table path: the steps that render ``chunk`` (at most
        :meth:`chunk_size` volumes ``(c, D, H, W)``), by name and in order (``transpose``,
        ``pairwise`` for slabs, ``gather``, ``reduce``, ``untranspose``), each a call without
        arguments, and the ``(c, views, H′, W′)`` images the last one writes. Running them in
        order renders the chunk as :meth:`forward` does.

        Raises:
            ValueError: on a path without a table (all but ``rows_voxels``, ``rows_slabs``).
        """
        return self._built().profile_steps(chunk)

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
        return _kernels.linear_matrix(self._spec, self.ray_plan())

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
        matrix = self._matrices.get(
            ("matrix", images.device), lambda: self.matrix().to(images.device)
        )
        flat = images.reshape(images.shape[0], -1).to(torch.float64)
        out = torch.sparse.mm(matrix.t(), flat.t()).t()
        return out.reshape(images.shape[0], *self.rig.volume_shape).to(images.dtype)

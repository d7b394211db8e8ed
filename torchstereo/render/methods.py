"""The rendering methods x of S (Eq. 8, 14–16): how a pixel is formed from what its ray meets.

Each method is one :class:`RenderingMethod` of :data:`RENDERING_METHODS`: linear with its
per-sample weights (``sum``, ``absorption``, ``slice``, ``volume``), or non-linear with its
:class:`Extremum` (``mip``, ``minip``). The renderer (:mod:`torchstereo.render.renderer`), its
kernels and the reference renderer (:mod:`torchstereo.testing.render`) read that table alone, so
a new method is one entry (plus its weights if it is linear).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch
from torch import Tensor

#: Value of a pixel whose ray never enters the cube.
BACKGROUND = 0.0


def sample_opacity(alpha: float, samples_per_voxel: int) -> float:
    """Per-sample opacity a = 1 − (1 − α)^(1/k) that keeps the opacity α per voxel length."""
    return 1.0 - (1.0 - alpha) ** (1.0 / samples_per_voxel)


@dataclass(frozen=True)
class Extremum:
    """A non-linear reduction x along a ray: its largest sample (MIP, Eq. 14) or its smallest.

    Attributes:
        reduce: ``reduce(samples, dim=d, out=None)``, the extremum of a tensor along ``d``.
        loses: the value a masked sample (outside the cube) takes so that it is never chosen.
        of_values: the extremum of a plain sequence of floats (the reference renderer).
        pairwise: ``pairwise(a, b, out=None)``, the elementwise extremum of two tensors (the
            slab table of x-neighbours); None: one tap per voxel only.
    """

    reduce: Callable[..., Tensor]
    loses: float
    of_values: Callable[[Iterable[float]], float]
    pairwise: Callable[..., Tensor] | None = None


MAXIMUM = Extremum(reduce=torch.amax, loses=-math.inf, of_values=max, pairwise=torch.maximum)
MINIMUM = Extremum(reduce=torch.amin, loses=math.inf, of_values=min, pairwise=torch.minimum)

#: ``weights(valid, order, length, opacity, normalize)`` → float64 ``(R, L)``: the weight of
#: each sample of each ray (order 0 nearest the camera; ``length`` its path length); invalid
#: samples (outside the cube) get 0.
RayWeights = Callable[[Tensor, Tensor, Tensor, float, bool], Tensor]


def path_length_weights(
    valid: Tensor, order: Tensor, length: Tensor, opacity: float, normalize: bool
) -> Tensor:
    """``sum``: the line integral Σ ℓᵢ cᵢ, each sample weighted by its path length ℓᵢ."""
    return torch.where(valid, length, torch.zeros_like(length))


def absorption_weights(
    valid: Tensor, order: Tensor, length: Tensor, opacity: float, normalize: bool
) -> Tensor:
    """``absorption`` (Eq. 15–16): a·(1 − a)^i for the sample of order i; with ``normalize``,
    divided by their sum, the accumulated opacity."""
    zero = torch.zeros_like(length)
    w = torch.where(valid, opacity * (1.0 - opacity) ** order.to(torch.float64), zero)
    if normalize:
        total = w.sum(dim=1, keepdim=True)
        w = torch.where(total > 0, w / torch.where(total > 0, total, 1.0), zero)
    return w


def unit_weights(
    valid: Tensor, order: Tensor, length: Tensor, opacity: float, normalize: bool
) -> Tensor:
    """``slice``/``volume``: the one point a pixel reads, with weight 1."""
    return torch.where(valid, torch.ones_like(length), torch.zeros_like(length))


@dataclass(frozen=True)
class RenderingMethod:
    """One rendering algorithm x of S (Eq. 8): how a pixel is formed from what its ray meets.

    A method reduces the samples along the ray either non-linearly, with an ``extremum``, or
    linearly, with ``weights`` fixed by the rig (then S(g) = A·g: ``Renderer.matrix()``). A
    method that ``reads_slices`` does not walk the ray: each pixel reads the point of its ray at
    the camera depth of one slice, that is one voxel (``"exact"`` and ``"nearest"``), with
    weight 1; with ``all_slices`` every slice is a view (views = cameras × D), else only the
    renderer's ``slice_index``. A new method is one entry of :data:`RENDERING_METHODS`.

    Attributes:
        name: the ``method`` argument of :class:`Renderer`.
        extremum: the reduction of a non-linear method (:data:`MAXIMUM`, :data:`MINIMUM`).
        weights: the per-sample weights of a linear method (:data:`RayWeights`).
        reads_slices: each pixel reads one point at a slice's depth instead of the whole ray.
        all_slices: every slice is a view (else the one slice ``slice_index``).
        normalizable: takes ``normalize=True`` (divide by the accumulated weight).
    """

    name: str
    extremum: Extremum | None = None
    weights: RayWeights | None = None
    reads_slices: bool = False
    all_slices: bool = False
    normalizable: bool = False

    def __post_init__(self) -> None:
        if (self.extremum is None) == (self.weights is None):
            raise ValueError(f"method {self.name!r} needs exactly one of extremum and weights")
        if self.reads_slices and self.extremum is not None:
            raise ValueError(f"method {self.name!r} reads slices: it is linear (weights)")

    @property
    def is_linear(self) -> bool:
        """S(g) = A·g with weights fixed by the rig."""
        return self.weights is not None

    @property
    def reads_one_slice(self) -> bool:
        """Each pixel reads the one slice ``slice_index`` (``slice``)."""
        return self.reads_slices and not self.all_slices


#: Every rendering method, by name, in the order of :data:`METHODS`.
RENDERING_METHODS: dict[str, RenderingMethod] = {
    m.name: m
    for m in (
        RenderingMethod("mip", extremum=MAXIMUM),
        RenderingMethod("minip", extremum=MINIMUM),
        RenderingMethod("sum", weights=path_length_weights),
        RenderingMethod("absorption", weights=absorption_weights, normalizable=True),
        RenderingMethod("slice", weights=unit_weights, reads_slices=True),
        RenderingMethod("volume", weights=unit_weights, reads_slices=True, all_slices=True),
    )
}
METHODS = tuple(RENDERING_METHODS)
LINEAR_METHODS = tuple(name for name, m in RENDERING_METHODS.items() if m.is_linear)


def rendering_method(method: str) -> RenderingMethod:
    """The entry of :data:`RENDERING_METHODS` named ``method``.

    Raises:
        ValueError: naming the allowed methods, if ``method`` is none of them.
    """
    if method not in RENDERING_METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return RENDERING_METHODS[method]


def ray_weights(
    method: str,
    valid: Tensor,
    order: Tensor,
    length: Tensor,
    *,
    opacity: float,
    normalize: bool = False,
) -> Tensor:
    """Weights of the linear reductions along each ray, float64 ``(R, L)``.

    ``sum``: the path length of each sample. ``absorption`` (Eq. 15–16): a·(1 − a)^i for the
    sample of order i (0 nearest the camera); with ``normalize``, divided by their sum.
    ``slice``/``volume``: 1. Invalid samples (outside the cube) get 0.

    Raises:
        ValueError: for an unknown method or one that is not linear (MIP, MinIP).
    """
    entry = rendering_method(method)
    if entry.weights is None:
        raise ValueError(f"method={method!r} is not linear: it has no ray weights")
    return entry.weights(valid, order, length, opacity, normalize)

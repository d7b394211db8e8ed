"""What each stage of an observer's chain declares about itself (docs/design.md, Pipeline).

The :class:`~torchstereo.observer.Observer` composes a background b, a signal s, the
visualization operator S (Eq. 7–16), the display operator T (Eq. 7, 17) and a readout
(channels and internal noise). It decides what it can do — the analytic path A K Aᵀ, one view
instead of two identical ones, the σ²I shortcut of white noise — from these small typed
interfaces alone, never from a class name or a method string. A new renderer or display only
has to state its capabilities to work everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from torch import Tensor


@runtime_checkable
class BackgroundStage(Protocol):
    """The data source b: a random background, ``sample(indices, seed, stream=…)`` →
    ``(B, D, H, W)``, or a source of given images with named parts, ``part(name, cls)`` → a
    :class:`~torchstereo.volumes.base.Part` (its ``size``, ``positions`` and
    ``sample(indices)``). What a new source implements, in one class:
    :mod:`torchstereo.volumes.base`."""

    #: Volume shape ``(D, H, W)``.
    shape: tuple[int, int, int]
    #: ``covariance(voxels)`` is known in closed form.
    has_analytic_covariance: bool
    #: σ² when the voxels are iid with that variance (white noise), else ``None``.
    white_variance: float | None
    #: Finite sources only: disjoint class blocks and volumes per block (else ``None``).
    streams: int | None
    n_per_stream: int | None
    #: Given images: the names of the parts (``("train", "test")``), else ``None``.
    parts: tuple[str, ...] | None
    #: A hash of the data a background reads (stored volumes), ``None`` for simulated ones.
    content_fingerprint: str | None

    def sample(self, indices, seed: int, *, stream: int = 0, device=None, out=None) -> Tensor: ...

    def part(self, name: str, cls: str) -> Any: ...

    def covariance(self, voxels) -> Tensor: ...


@runtime_checkable
class SignalStage(Protocol):
    """The signal s, added to the voxels before S (``space == "volume"``) or to each view."""

    space: str
    amplitude: float
    #: The chain adds s to the signal-present class (False: given images hold it already).
    added: bool
    #: s is known, so Δ = U T S s is too (False: Δ only from the class means).
    known: bool
    #: A hash of values given as data (a user's known Δ), ``None`` when the config says it all.
    content_fingerprint: str | None

    def volume(self, *, device=None) -> Tensor: ...

    def image(self, shape: tuple[int, int], *, device=None) -> Tensor: ...


@runtime_checkable
class RendererStage(Protocol):
    """S: ``(B, D, H, W)`` → ``(B, views, H′, W′)``; linear ones have a sparse matrix A."""

    #: S(g) = A·g: ``matrix()`` and ``adjoint()`` exist.
    is_linear: bool
    #: Every view equals every other pixel for pixel (stereo at β = 0).
    views_identical: bool
    #: Each pixel reads exactly one voxel with weight 1 (iid voxels give iid pixels).
    selects_voxels: bool
    #: The views are the volume's slices (volumetric readouts and a 3-D region of interest).
    views_are_slices: bool

    def output_shape(self, volume_shape: tuple[int, int, int]) -> tuple[int, int, int]: ...

    def matrix(self) -> Tensor: ...

    def __call__(self, volumes: Tensor) -> Tensor: ...


@runtime_checkable
class DisplayStage(Protocol):
    """T: ``(B, views, H, W)`` → the same shape; random members draw per (seed, stream, i)."""

    is_linear: bool
    #: T(x) = x (the paper's Eq. 17).
    is_identity: bool
    #: Identical input views give identical output views.
    preserves_identical_views: bool
    #: A hash of the data read from a file (a measured map), ``None`` otherwise.
    content_fingerprint: str | None

    def matrix(self, image_shape: Sequence[int]) -> Tensor: ...

    def __call__(
        self, images: Tensor, *, indices=None, seed: int = 0, stream: int = 0
    ) -> Tensor: ...


@runtime_checkable
class ReadoutStage(Protocol):
    """Channels U: ``(B, views, H, W)`` → ``(B, n_outputs)`` with v = Uᵀ vec(L)."""

    def n_outputs(self, views: int) -> int: ...

    def matrix(self, image_shape: Sequence[int]) -> Tensor: ...

    def __call__(self, images: Tensor) -> Tensor: ...

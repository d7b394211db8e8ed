"""The background interface: reproducible batches of voxel volumes and their known moments.

Two kinds of data source stand behind it (docs/design.md, Observers on given images):

- **a simulated background** draws as many volumes as asked: :meth:`Background.sample` gives
  volume ``i`` of class stream ``s`` under ``seed``. It has no parts (:attr:`Background.parts`
  is ``None``); stored volumes (:class:`~torchstereo.volumes.from_file.FileVolumes`) serve the
  same interface from disjoint blocks of a file, one per stream.
- **a source of given images** holds a fixed set of images and names its parts: the training
  images that estimate the moments and the test images that the template scores.
  :attr:`Background.parts` names them (``("train", "test")``), and
  ``source.part(name, cls)`` returns a :class:`Part`: the images of one class in one part,
  with their :attr:`Part.size`, their :attr:`Part.positions` in the class's stack, and
  :meth:`Part.sample` that serves image ``i`` of the part. An observer on such a source asks
  for a part by name (:meth:`torchstereo.observer.Observer.on_part`); nothing else depends on
  how the source stores or splits its images.

A new source of given images is one class: a :class:`Background` subclass that sets
:attr:`~Background.parts`, returns a :class:`Part` from :meth:`~Background.part` (given the
positions it serves and a ``read(positions)`` that returns those items), and implements
:meth:`~Background.mean_value`, :attr:`~Background.content_fingerprint` (what identifies its
data in a run) and, when its data can change under the run, ``verify_unchanged()`` (refuse in
one line, before anything is written). It also sets :attr:`~Background.n_per_stream` to the
largest training part, the count ``n_images: null`` takes.
"""

from __future__ import annotations

import abc
import warnings
from collections.abc import Callable, Sequence

import numpy as np
import torch

from torchstereo._validate import as_indices, as_uint64, as_voxels
from torchstereo.random import volume_generators
from torchstereo.volumes._parallel import volume_threads

__all__ = ["CLASSES", "Background", "Part", "has_part", "tensor_view"]

#: The two image classes, in the order every part, stream and result lists them.
CLASSES = ("absent", "present")


def tensor_view(array: np.ndarray) -> torch.Tensor:
    """``torch.from_numpy(array)``, without PyTorch's warning for a read-only array (a view of
    a memmap opened with ``mode="r"``, an array the caller froze), which is only read."""
    if array.flags.writeable:
        return torch.from_numpy(array)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(array)


class Part:
    """One named part of a source of given images: the images of class ``cls`` used for
    ``name`` (``"train"``: the moments; ``"test"``: the decision variables).

    Image ``i`` of the part (``0 <= i < size``) is item ``positions[i]`` of the class's stack;
    :meth:`sample` serves a batch of them in that order.

    Args:
        name: the part's name (one of its source's :attr:`Background.parts`).
        cls: ``"absent"`` or ``"present"``.
        positions: int64 positions in the class's stack of the images served, in order.
        read: ``read(positions)`` → the NumPy array ``(b, *shape)`` of those items, of
            ``dtype``'s NumPy type (a view of the user's array where it needs no conversion).
        shape: the item's shape ``(views or slices, H, W)``.
        dtype: ``torch.float32``, or ``torch.float64`` for images that float32 would round.
    """

    def __init__(
        self,
        name: str,
        cls: str,
        positions: np.ndarray,
        read: Callable[[np.ndarray], np.ndarray],
        *,
        shape: tuple[int, int, int],
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.name = str(name)
        self.cls = str(cls)
        self.positions = np.asarray(positions, dtype=np.int64)
        self._read = read
        self.shape = tuple(int(s) for s in shape)
        self.dtype = dtype

    @property
    def size(self) -> int:
        """Images the part holds."""
        return len(self.positions)

    def sample(self, indices, *, device=None, out: torch.Tensor | None = None) -> torch.Tensor:
        """Images ``indices`` of the part, ``(B, *shape)`` of :attr:`dtype`.

        ``out``: a contiguous buffer of :attr:`dtype` and that shape to fill and return on a
        device (one of another type, such as the loop's float32 buffer for float64 images, is
        not used: it would round them). On the CPU the items are returned as read, without a
        copy where they are a view of the user's array: a buffer there would only cost a pass
        over the batch (the chain reads its input and writes new tensors).
        """
        index = as_indices(indices)
        if index.numel() and int(index.max()) >= self.size:
            raise ValueError(
                f"index {int(index.max())} is beyond the {self.size} {self.cls} images of the "
                f"{self.name} part; indices must lie in [0, {self.size - 1}]"
            )
        device = torch.device("cpu") if device is None else torch.device(device)
        if device.type == "cpu" and index.numel():
            out = None
        out = self._output(index.numel(), device, out)
        if index.numel() == 0:
            return out
        dtype = np.float64 if self.dtype == torch.float64 else np.float32
        block = np.ascontiguousarray(self._read(self.positions[index.numpy()]), dtype=dtype)
        images = tensor_view(block)
        return images if out is None else out.copy_(images)

    def _output(self, batch: int, device, out: torch.Tensor | None) -> torch.Tensor | None:
        device = torch.device("cpu") if device is None else torch.device(device)
        if out is not None and out.dtype == self.dtype:
            expected = (batch, *self.shape)
            if tuple(out.shape) != expected or not out.is_contiguous():
                raise ValueError(
                    f"out must be a contiguous {self.dtype} tensor of shape {expected}, got "
                    f"{tuple(out.shape)}"
                )
            return out
        if device.type == "cpu" and batch:
            return None
        return torch.empty((batch, *self.shape), dtype=self.dtype, device=device)

    def __repr__(self) -> str:
        return f"Part({self.name!r}, {self.cls!r}, size={self.size})"


class Background(abc.ABC):
    """A random background ``b``: volumes ``(D, H, W)`` in data units, float32.

    Subclasses implement the moments and how a batch is filled: a simulated background
    implements :meth:`_sample` (given one generator per volume); a finite source that reads its
    volumes rather than drawing them overrides :meth:`_fill` (and :meth:`_check_request` for
    the indices and streams it can serve). :meth:`sample` checks the arguments common to every
    background and prepares ``out`` first, so neither hook repeats those checks.
    ``sample(indices, seed, stream=s)`` returns volume ``i`` as a function of
    ``(seed, s, i)`` only; see :mod:`torchstereo.random` for how the streams are built
    and why the signal-absent (stream 0) and signal-present (stream 1) classes are independent.
    On the CPU a call splits its volumes between ``torch.get_num_threads()`` threads, with
    PyTorch's intra-op threads set to 1 for its duration (:mod:`torchstereo.volumes._parallel`).

    What a background declares about itself, so that an observer can choose its path from
    these attributes alone: :attr:`has_analytic_covariance`, :attr:`white_variance`,
    :attr:`streams`, :attr:`n_per_stream` and :attr:`parts`. A source of given images serves
    its images through :meth:`part` instead of :meth:`sample` (module docstring: the interface
    a new source implements).
    """

    #: True where :meth:`covariance` is known in closed form.
    has_analytic_covariance: bool = False

    #: Finite sources (stored volumes) only: the number of disjoint blocks of volumes, one per
    #: class stream; stream ``s`` may be ``0 … streams - 1``. ``None`` for a simulated
    #: background, whose every stream ``[0, 2**64)`` holds unlimited volumes.
    streams: int | None = None

    #: Finite sources only: volumes per stream block (valid indices ``0 … n_per_stream - 1``).
    #: ``None`` for a simulated background (any index in ``[0, 2**63)``).
    n_per_stream: int | None = None

    #: Sources of given images only: the names of their parts (``("train", "test")``), each
    #: served by :meth:`part`. ``None`` for a simulated background or stored volumes, which
    #: serve as many images as asked of any class stream through :meth:`sample`.
    parts: tuple[str, ...] | None = None

    #: A hash of the data the background reads (stored volumes): part of a run's fingerprint,
    #: so that changed data are recomputed. ``None`` for a simulated background.
    content_fingerprint: str | None = None

    def __init__(self, shape: tuple[int, int, int]):
        self._shape = tuple(int(s) for s in shape)

    def part(self, name: str, cls: str) -> Part:
        """Part ``name`` (one of :attr:`parts`) of class ``cls`` (``"absent"`` or
        ``"present"``): a source of given images implements it; a simulated one has no parts."""
        raise ValueError(
            f"{type(self).__name__} has no parts: it serves as many images as asked of any "
            "class stream (sample(indices, seed, stream=…))"
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        """Volume shape ``(D, H, W)`` = ``(z, y, x)``."""
        return self._shape

    @property
    def numel(self) -> int:
        """Voxels per volume, ``D·H·W``."""
        depth, height, width = self._shape
        return depth * height * width

    @property
    def white_variance(self) -> float | None:
        """σ² when the voxels are iid with variance σ² (white noise, ``K = σ²·I``), else ``None``.

        ``None`` here: a background is white only where it says so (:class:`WhiteNoise`).
        """
        return None

    def sample(
        self,
        indices: torch.Tensor | Sequence[int] | range,
        seed: int,
        *,
        stream: int = 0,
        device: torch.device | str | None = None,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Volumes ``indices`` of class ``stream`` under ``seed``: float32 ``(B, D, H, W)``.

        Args:
            indices: 1-D non-negative integer indices (tensor, array, sequence or range);
                duplicates give identical volumes.
            seed: run seed in ``[0, 2**64)``.
            stream: class stream in ``[0, 2**64)``: 0 signal-absent, 1 signal-present.
            device: where the volumes are returned (random numbers are always drawn on the
                CPU, so the result does not depend on the device beyond round-off).
            out: optional contiguous float32 ``(B, D, H, W)`` tensor on ``device`` to write
                into and return. Reusing one buffer per class avoids touching fresh memory on
                every batch (first-touch page faults cost about as much as white noise).
        """
        index = as_indices(indices)
        seed = as_uint64("seed", seed)
        stream = as_uint64("stream", stream)
        self._check_request(index, stream)
        out = self._output(index.numel(), device, out)
        if index.numel() == 0:
            return out
        return self._fill(index, seed, stream, out)

    def _output(
        self, batch: int, device: torch.device | str | None, out: torch.Tensor | None
    ) -> torch.Tensor:
        """``out`` checked (contiguous float32 ``(batch, D, H, W)`` on ``device``), or a new one."""
        if out is not None and device is None:
            device = out.device
        device = torch.device("cpu") if device is None else torch.device(device)
        expected = (batch, *self._shape)
        if out is None:
            out = torch.empty(expected, dtype=torch.float32, device=device)
        elif (
            tuple(out.shape) != expected
            or out.dtype != torch.float32
            or not out.is_contiguous()
            or out.device.type != device.type
        ):
            raise ValueError(
                f"out must be a contiguous float32 tensor of shape {expected} on {device}, "
                f"got {out.dtype} {tuple(out.shape)} on {out.device}"
            )
        return out

    def _check_request(self, index: torch.Tensor, stream: int) -> None:
        """Refuse indices or a stream this background cannot serve; a simulated one serves all.

        Called by :meth:`sample` before any work, also for an empty batch. ``index`` is the
        checked CPU int64 tensor, ``stream`` the checked int.
        """
        return None

    def _fill(self, index: torch.Tensor, seed: int, stream: int, out: torch.Tensor) -> torch.Tensor:
        """Write volumes ``index`` (non-empty, checked) of ``stream`` under ``seed`` into ``out``.

        The simulated backgrounds: one generator per volume (:func:`volume_generators`), then
        :meth:`_sample` with the volume threads of :mod:`torchstereo.volumes._parallel`.
        """
        generators = volume_generators(seed, stream, index)
        with volume_threads():
            return self._sample(generators, out)

    def _sample(self, generators: list[torch.Generator], out: torch.Tensor) -> torch.Tensor:
        """Fill ``out`` (float32 ``(B, D, H, W)``) with one volume per generator; return it."""
        raise NotImplementedError(
            f"{type(self).__name__} must implement _sample (one volume per generator) or "
            "override _fill (volumes that are read, not drawn)"
        )

    @abc.abstractmethod
    def mean_value(self) -> float:
        """Ensemble mean of a voxel, in data units."""

    def covariance(self, voxels: torch.Tensor | Sequence[int]) -> torch.Tensor:
        """Analytic covariance between voxels (flat indices, raveled (z, y, x) order).

        Returns:
            float64 ``(n, n)`` on the CPU.

        Raises:
            ValueError: if the covariance is not known in closed form, or ``voxels`` is not a
                1-D tensor of flat indices in ``[0, D·H·W)``.
        """
        if not self.has_analytic_covariance:
            raise ValueError(
                f"{type(self).__name__} has no analytic covariance "
                "(has_analytic_covariance is False); estimate it from samples"
            )
        return self._covariance(as_voxels(voxels, self._shape))

    def _covariance(self, voxels: torch.Tensor) -> torch.Tensor:
        raise ValueError(f"{type(self).__name__} has no analytic covariance")

    def covariance_bytes(self, n_voxels: int) -> int:
        """Peak bytes :meth:`covariance` needs for ``n_voxels`` voxels (the result and its
        temporaries), for the memory estimate made before any work."""
        return 2 * 8 * n_voxels * n_voxels

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self._config().items())
        return f"{type(self).__name__}({fields})"

    def _config(self) -> dict:
        return {"size": self._shape}


def has_part(background, name: str) -> bool:
    """Whether ``background`` is a source with a part ``name`` (given images with ``"test"``
    images); any object with or without :attr:`Background.parts`."""
    return name in (getattr(background, "parts", None) or ())

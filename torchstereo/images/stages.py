"""The user's images as the stages of an observer's chain.

See docs/design.md, Observers on given images.

The chain of a simulated experiment is ``b (+ s) → S → T → readout``. Given images already are
the displayed data of both classes, so the stages become:

- :class:`UserImages`, the background b: two :class:`~torchstereo.images.stacks.ImageStack`
  (signal-absent, signal-present) split into two named parts, ``"train"`` and ``"test"``
  (:meth:`UserImages.part`, the data-source interface of :mod:`torchstereo.volumes.base`);
- :class:`GivenViews`, S: the identity, the item seen as ``(views or slices, H, W)``;
- :class:`InDataSignal`, s: the signal is in the present images already and is never added;
  when it is known (an image, a volume, or a signal config) it is Δ for the known-difference
  estimator, otherwise Δ is estimated from the class means.

The display T and the readout are the project's own: channels (Laguerre–Gauss per view, dense
DoG with internal noise, the Platiša designs on volumes) apply to given images as to rendered
ones.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

from torchstereo.images.stacks import ImageStack
from torchstereo.volumes.base import CLASSES, Background, Part

__all__ = ["GivenViews", "InDataSignal", "PARTS", "SPLITS", "UserImages"]

#: The parts of given images: ``train`` estimates the moments (and fits the slice templates of
#: the two-stage designs), ``test`` gives the decision variables and the empirical AUC.
PARTS = ("train", "test")
#: ``holdout``: a seeded fraction of each class is kept out of training for testing;
#: ``resubstitution``: every image trains the template and is tested on it (optimistic);
#: ``given``: the test images are given apart from the training images.
SPLITS = ("holdout", "resubstitution", "given")


class UserImages(Background):
    """The signal-absent and signal-present images of the user, as a source with two parts.

    ``part("train", cls)`` holds the training images of class ``cls`` (``"absent"`` or
    ``"present"``), ``part("test", cls)`` its test images (:class:`~torchstereo.volumes.base.Part`:
    their size, their positions in the class's stack, and the images by index). The split:

    - ``holdout``: a seeded random ``round(test_fraction · N_c)`` images of each class are test
      images and the rest train; the permutation of class c comes from
      ``(seed, c, split_index, tag="holdout")`` alone (:mod:`torchstereo.random`), so split 0
      is the same for every modality of a study whose classes hold the same number of cases;
    - ``resubstitution``: every image trains and is tested (the AUC is optimistic);
    - ``given``: ``test=(absent_test, present_test)`` are the test images, and every image of
      ``absent`` and ``present`` trains.

    Each class trains on all of its own training images: with unequal classes the training
    parts differ in size, and :attr:`n_per_stream` (what ``n_images: null`` takes) is the
    larger. The images are served only through the parts: :meth:`sample` with a class stream
    is refused.

    Precision: images stored in float64 (or in integers wider than 16 bits, which float32 does
    not hold exactly) are served in float64 (:attr:`dtype`), so that nothing is rounded before
    the moments; every other type is exact in float32, the type of rendered images.

    Args:
        absent, present: the two classes (anything :class:`ImageStack` reads).
        layout: ``images``, ``views``, ``volumes`` or ``None`` (from the shape).
        dataset: the array or dataset name inside both files (``.npz``, HDF5).
        split: one of :data:`SPLITS`; ``None``: ``given`` with ``test``, else ``holdout``.
        test_fraction: fraction of each class held out (holdout only), in (0, 1).
        seed: the run seed (the holdout permutation).
        test: ``(absent_test, present_test)``, the test images of a ``given`` split (or
            ``test_absent`` and ``test_present``, the config's spelling).
        split_index: which of the seeded holdout splits (repeated splits, 0 for one).
        scan: check every image now; ``False`` leaves it to the run, which scans after its
            checks of the sizes (:func:`torchstereo.engine.grid.check_points`), so that a stack
            too large for the run is refused from its headers before it is read.
    """

    has_analytic_covariance = False
    parts = PARTS

    def __init__(
        self,
        *,
        absent,
        present,
        layout: str | None = None,
        dataset: str | None = None,
        split: str | None = "holdout",
        test_fraction: float = 0.5,
        seed: int = 0,
        test=None,
        test_absent=None,
        test_present=None,
        split_index: int = 0,
        scan: bool = True,
    ) -> None:
        if test is None and (test_absent is not None or test_present is not None):
            if test_absent is None or test_present is None:
                raise ValueError(
                    "test images need both classes: test_absent and test_present, got only "
                    f"{'test_absent' if test_present is None else 'test_present'}"
                )
            test = (test_absent, test_present)
        split = ("given" if test is not None else "holdout") if split is None else split
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if (split == "given") != (test is not None):
            raise ValueError(
                "split=given needs the test images (test=(absent_test, present_test)), and "
                f"test images need split=given; got split={split!r} with "
                f"{'no ' if test is None else ''}test images"
            )
        fraction = float(test_fraction)
        if split == "holdout" and not (0.0 < fraction < 1.0):
            raise ValueError(
                f"test_fraction must lie in (0, 1) for split=holdout, got {test_fraction!r}"
            )
        self.stacks = (
            ImageStack(absent, layout=layout, dataset=dataset, name="absent"),
            ImageStack(present, layout=layout, dataset=dataset, name="present"),
        )
        self.test_stacks = None
        if test is not None:
            if not isinstance(test, tuple | list) or len(test) != 2:
                raise ValueError(
                    "test must be a pair (absent_test, present_test) of image stacks, got "
                    f"{type(test).__name__}"
                )
            self.test_stacks = (
                ImageStack(test[0], layout=layout, dataset=dataset, name="absent test"),
                ImageStack(test[1], layout=layout, dataset=dataset, name="present test"),
            )
        first = self.stacks[0]
        for stack in (*self.stacks, *(self.test_stacks or ())):
            if stack.layout != first.layout or stack.item_shape != first.item_shape:
                raise ValueError(
                    f"the classes differ in shape: absent images are {first.layout} "
                    f"{first.item_shape}, {stack.name} images {stack.layout} "
                    f"{stack.item_shape}; every stack must hold images of one shape"
                )
        super().__init__(first.shape3)
        self.layout = first.layout
        self.split = split
        self.test_fraction = fraction if split == "holdout" else 0.0
        self.seed = int(seed)
        self.split_index = int(split_index)
        self.dtype = _serving_dtype(self.stacks, self.test_stacks)
        self._content_fingerprint: str | None = None
        self._grand: float | None = None
        self._set_split()
        self.scanned = False
        if scan:
            self.scan()  # every image checked once, before any work

    def _set_split(self) -> None:
        self._positions = self._split()
        counts = {cls: len(self._positions["train", cls]) for cls in CLASSES}
        self.n_per_stream = max(counts.values())
        if min(counts.values()) < 2:
            raise ValueError(
                f"split={self.split} leaves {counts['absent']} absent and {counts['present']} "
                f"present training image(s) (absent {self.stacks[0].n}, present "
                f"{self.stacks[1].n} images); each class needs at least 2"
            )

    def with_split(self, split_index: int) -> UserImages:
        """The same images under holdout split ``split_index`` (the stacks are shared, not read
        or scanned again)."""
        if self.split != "holdout":
            raise ValueError(f"repeated splits need split=holdout, got split={self.split!r}")
        other = copy.copy(self)
        other.split_index = int(split_index)
        other._content_fingerprint = None
        other._set_split()
        return other

    def _split(self) -> dict[tuple[str, str], np.ndarray]:
        """Positions in its class's stack of each part's images, by ``(part, class)``."""
        from torchstereo.random import index_generators

        positions = {}
        for index, (cls, stack) in enumerate(zip(CLASSES, self.stacks)):
            if self.split == "resubstitution":
                train = test = np.arange(stack.n)
            elif self.split == "given":
                train, test = np.arange(stack.n), np.arange(self.test_stacks[index].n)
            else:
                n_test = int(round(self.test_fraction * stack.n))
                if not 1 <= n_test <= stack.n - 2:
                    raise ValueError(
                        f"test_fraction={self.test_fraction} of the {stack.n} {stack.name} images "
                        f"holds out {n_test}: keep at least 1 for testing and 2 for training"
                    )
                generator = index_generators(self.seed, index, [self.split_index], tag="holdout")
                order = torch.randperm(stack.n, generator=generator[0]).numpy()
                train, test = np.sort(order[n_test:]), np.sort(order[:n_test])
            positions["train", cls], positions["test", cls] = train, test
        return positions

    def part(self, name: str, cls: str) -> Part:
        """The ``name`` images (``"train"`` or ``"test"``) of class ``cls`` (``"absent"`` or
        ``"present"``); the test images of a ``given`` split are read from the test stacks."""
        if name not in PARTS or cls not in CLASSES:
            raise ValueError(
                f"given images have the parts {PARTS} of the classes {CLASSES}, got "
                f"part({name!r}, {cls!r})"
            )
        index = CLASSES.index(cls)
        stack = self.stacks[index]
        if name == "test" and self.test_stacks is not None:
            stack = self.test_stacks[index]
        dtype = np.float64 if self.dtype == torch.float64 else np.float32
        read = functools.partial(stack.read, dtype=dtype)
        return Part(name, cls, self._positions[name, cls], read, shape=self.shape, dtype=self.dtype)

    def _check_request(self, index: Tensor, stream: int) -> None:
        raise ValueError(
            "given images are served by part, not by class stream: "
            "part(name, cls).sample(indices) with name in ('train', 'test')"
        )

    def scan(self) -> None:
        """The one pass over every stack before any work (:meth:`ImageStack.scan`)."""
        stacks = (*self.stacks, *(self.test_stacks or ()))
        sums = [stack.scan() * stack.n * stack.numel for stack in stacks]
        self._grand = sum(sums) / sum(stack.n * stack.numel for stack in stacks)
        self.scanned = True

    def mean_value(self) -> float:
        if self._grand is None:
            self.scan()
        return self._grand

    @property
    def content_fingerprint(self) -> str:
        """SHA-256 of every stack's content and the split (its identity in a run)."""
        if self._content_fingerprint is None:
            import hashlib

            stacks = (*self.stacks, *(self.test_stacks or ()))
            text = ",".join(stack.fingerprint for stack in stacks) + f",{self.split}"
            if self.split_index:
                text += f",split_index={self.split_index}"
            self._content_fingerprint = hashlib.sha256(text.encode()).hexdigest()
        return self._content_fingerprint

    def verify_unchanged(self) -> None:
        """Refuse (one line) images edited since the run took their fingerprint: the files of
        every stack, training and test, and memory-mapped arrays
        (:meth:`~torchstereo.images.stacks.ImageStack.verify_unchanged`)."""
        for stack in (*self.stacks, *(self.test_stacks or ())):
            stack.verify_unchanged()

    def _config(self) -> dict:
        return {
            "absent": self.stacks[0].where,
            "present": self.stacks[1].where,
            "layout": self.layout,
            "split": self.split,
        }


def _serving_dtype(stacks, test_stacks) -> torch.dtype:
    """float64 where some stack holds float64 (or wider) or integers wider than 16 bits, whose
    values float32 would round; float32 otherwise."""
    for stack in (*stacks, *(test_stacks or ())):
        for dtype in stack.dtypes:
            dtype = np.dtype(dtype)
            wide_int = dtype.kind in "iu" and dtype.itemsize > 2
            if (dtype.kind == "f" and dtype.itemsize > 4) or wide_int:
                return torch.float64
    return torch.float32


class GivenViews(nn.Module):
    """S = I for given images: the item ``(views or slices, H, W)`` is what the display shows.

    ``layout="volumes"`` declares the views to be the volume's slices (the Platiša designs and
    a 3-D region of interest read them); view sets and 2D images are views.
    """

    method = "given"
    is_linear = True
    #: S = I: the observer passes the images on without rendering them.
    is_identity = True
    views_identical = False
    selects_voxels = True

    def __init__(self, *, layout: str | None = None) -> None:
        super().__init__()
        self.layout = layout
        self._shape: tuple[int, int, int] | None = None

    @property
    def views_are_slices(self) -> bool:
        return self.layout == "volumes"

    def output_shape(self, volume_shape: tuple[int, int, int]) -> tuple[int, int, int]:
        self._shape = tuple(int(s) for s in volume_shape)
        return self._shape

    def matrix(self) -> Tensor:
        """The identity, sparse float64 ``(V·H·W, V·H·W)``."""
        if self._shape is None:
            raise ValueError("GivenViews: call output_shape(item shape) first")
        n = math.prod(self._shape)
        index = torch.arange(n)
        return torch.sparse_coo_tensor(
            torch.stack([index, index]), torch.ones(n, dtype=torch.float64), (n, n)
        ).coalesce()

    def forward(self, volumes: Tensor) -> Tensor:
        return volumes


class InDataSignal:
    """The signal of given images: already in the signal-present class, never added.

    ``values``: ``None`` (Δ unknown: estimated from the class means), an image ``(H, W)`` or an
    item-shaped array ``(V, H, W)``/``(D, H, W)`` (array, tensor or ``.npy`` path), or a signal
    config of the project (``{"kind": "gaussian2d", "variance": 4, "amplitude": 0.5}``, built
    for the item's shape): the known Δ = E[present] − E[absent] of the known-difference
    estimator.
    """

    space = "volume"
    added = False

    def __init__(self, values=None) -> None:
        self._given = values
        self._values: Tensor | None = None
        self.known = values is not None

    @property
    def amplitude(self) -> float:
        return float(self._values.abs().max()) if self._values is not None else math.nan

    def bind(self, shape3: tuple[int, int, int]) -> InDataSignal:
        """Build Δ for items of ``shape3`` (called once the images' shape is known)."""
        views, height, width = shape3
        given = self._given
        if given is None:
            self._values = torch.zeros(shape3)
            return self
        if isinstance(given, Mapping) or hasattr(given, "keys"):
            from torchstereo.config import make_signal

            keys = ("kind", "amplitude", "variance", "center")
            spec = {key: value for key, value in dict(given).items() if key in keys}
            signal = make_signal(**spec, units="data", size=list(shape3))
            values = signal.volume() if signal.space == "volume" else signal.image((height, width))
        else:
            if isinstance(given, str) or hasattr(given, "__fspath__"):
                values = torch.from_numpy(np.load(given, allow_pickle=False))
            else:
                values = torch.as_tensor(np.asarray(given))
        values = torch.as_tensor(values, dtype=torch.float32)
        if values.ndim == 2 and tuple(values.shape) == (height, width):
            values = values.expand(views, height, width)
        if tuple(values.shape) != tuple(shape3) or not bool(torch.isfinite(values).all()):
            raise ValueError(
                f"signal must be a finite image (H, W) = {(height, width)} or an item {shape3} "
                f"like the images; got shape {tuple(values.shape)}"
            )
        self._values = values.contiguous()
        return self

    @property
    def content_fingerprint(self) -> str | None:
        """SHA-256 of a known Δ's values (given as data, not by config keys), else ``None``."""
        return _values_fingerprint(self._values) if self.known else None

    def volume(self, *, device=None) -> Tensor:
        if self._values is None:
            raise ValueError("InDataSignal: bind(shape) first")
        return self._values.to(device)

    def image(self, shape: tuple[int, int], *, device=None) -> Tensor:
        raise ValueError("the signal of given images is an item (views, H, W), not an image")


def _values_fingerprint(values: Tensor) -> str:
    import hashlib

    array = values.detach().cpu().contiguous().numpy()
    return hashlib.sha256(str(array.shape).encode() + array.tobytes()).hexdigest()

"""The background interface: reproducible batches of voxel volumes and their known moments."""

from __future__ import annotations

import abc
from collections.abc import Sequence

import torch

from torchstereo._validate import as_indices, as_uint64, as_voxels
from torchstereo.random import volume_generators
from torchstereo.volumes._parallel import volume_threads

__all__ = ["Background"]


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
    :attr:`streams` and :attr:`n_per_stream`.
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

    #: Given images only: the class streams of the test images (absent, present), which a
    #: finished run reads for the decision variables; ``None`` for every other background.
    test_streams: tuple[int, int] | None = None

    #: A hash of the data the background reads (stored volumes): part of a run's fingerprint,
    #: so that changed data are recomputed. ``None`` for a simulated background.
    content_fingerprint: str | None = None

    def __init__(self, shape: tuple[int, int, int]):
        self._shape = tuple(int(s) for s in shape)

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

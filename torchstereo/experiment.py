"""The experiment in memory: one observer's moments, its estimate, and its test decisions.

See docs/design.md, Observers on given images.

``Experiment(point)`` runs the statistics of one built grid point (an
:class:`~torchstereo.observer.Observer` and an :class:`~torchstereo.config.EstimatorSpec`,
checked by :func:`~torchstereo.engine.grid.build_points`) with everything held in memory:

1. :meth:`Experiment.moments`: the float64 moments of each class of training images
   (:class:`~torchstereo.stats.CovarianceAccumulator`), batch by batch in the order of the
   streaming loop, and the readout vectors of the first ``estimator.interval_sample`` images of
   each class for the valid interval; each class with its own number of images;
2. :meth:`Experiment.estimate`: the estimator on those moments (docs/design.md, Statistics 2–3
   and 9), through the same function the run folder's pass calls
   (:func:`torchstereo.engine.estimate.estimate`);
3. :meth:`Experiment.decide`: the template ``w = K⁺Δ`` on every test image, ``t = wᵀv``, and
   the empirical AUC with its interval (:func:`torchstereo.stats.summarize_decisions`).

The batches, their order and the accumulators are the streaming loop's, so the moments are
those of ``run(cfg)`` on the same images bit for bit, and the estimate is the same number.
What is left out is what only a run folder needs: checkpoints, the folder lock, TensorBoard,
``results.h5`` and the log lines.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["Experiment", "Moments", "single_thread_linalg"]

#: Matrices up to this side are factorised with one CPU thread (:func:`single_thread_linalg`).
SMALL_LINALG_P = 1024


@dataclass
class Moments:
    """The training moments of both classes and the readout sample of each (``None`` where
    none was kept)."""

    absent: Any
    present: Any
    absent_sample: torch.Tensor | None = None
    present_sample: torch.Tensor | None = None

    @property
    def samples(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        return self.absent_sample, self.present_sample


@contextlib.contextmanager
def single_thread_linalg(p: int):
    """One intra-op thread for the factorisations of a ``p × p`` matrix on the CPU.

    A small eigendecomposition is a few milliseconds on one thread, but with two threads on a
    machine where another process keeps one core busy, the threads wait on each other at every
    barrier and the same call can take seconds. Above :data:`SMALL_LINALG_P` the threads pay.
    """
    if p > SMALL_LINALG_P:
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class Experiment:
    """The statistics of one built grid point, in memory.

    Args:
        point: a :class:`~torchstereo.engine.grid.GridPoint` (observer, estimator, config).
        seed: the run seed (display and internal noise are reproducible per image).
        batch_size: images per batch, as the streaming loop takes them.
    """

    def __init__(self, point, *, seed: int, batch_size: int) -> None:
        self.point = point
        self.observer = point.observer
        self.estimator = point.estimator
        self.seed = int(seed)
        self.batch_size = int(batch_size)

    # ------------------------------------------------------------------ 1. moments
    def class_sizes(self, n_images: int) -> dict[str, int]:
        """Training images of each class: ``n_images``, or fewer where a source of given images
        holds fewer in that class's training part (:func:`torchstereo.engine.loop.class_sizes`)."""
        from torchstereo.engine.loop import class_sizes

        held = class_sizes(self.observer, self.estimator.classes)
        n_images = int(n_images)
        return {cls: n_images if n is None else min(n_images, n) for cls, n in held.items()}

    @torch.no_grad()
    def moments(self, n_images: int) -> Moments:
        """The moments of ``n_images`` training images per class (each class its own count
        where the source holds fewer), and the readout sample of the interval."""
        from torchstereo.engine.estimate import sample_rows
        from torchstereo.stats import CovarianceAccumulator

        observer = self.observer
        sizes = self.class_sizes(n_images)
        rows = sample_rows([self.point], max(sizes.values()))
        out: dict[str, Any] = {}
        samples: dict[str, torch.Tensor | None] = {}
        for cls, n in sizes.items():
            accumulator = CovarianceAccumulator(observer.p_accumulated, device=observer.device)
            kept = min(rows, n)
            sample = None
            for start in range(0, n, self.batch_size):
                indices = torch.arange(start, min(start + self.batch_size, n))
                vectors = observer(indices, seed=self.seed, cls=cls)
                accumulator.update(vectors)
                if start < kept:
                    if sample is None:
                        sample = vectors.new_zeros((kept, vectors.shape[1]))
                    stop = min(start + len(indices), kept)
                    sample[start:stop].copy_(vectors[: stop - start])
            out[cls], samples[cls] = accumulator, sample
        return Moments(out["absent"], out.get("present"), samples["absent"], samples.get("present"))

    # ------------------------------------------------------------------ 2. estimate
    def estimate(self, moments: Moments):
        """The final estimate and its valid interval (an
        :class:`~torchstereo.stats.SNRResult`)."""
        from torchstereo.engine.estimate import estimate

        samples = moments.samples if moments.absent_sample is not None else None
        with single_thread_linalg(self.observer.p_accumulated):
            return estimate(
                self.point, moments.absent, moments.present, final=True, samples=samples
            )

    def influence(self, result, moments: Moments):
        """The relative influence ψ/T of each sampled image of each class on T̂ (float64
        NumPy arrays, ``None`` where there is none), for paired comparisons of estimates from
        the same images (:func:`torchstereo.stats.influence_per_image`)."""
        from torchstereo.stats import influence_per_image

        if moments.absent_sample is None:
            return None
        with single_thread_linalg(self.observer.p_accumulated):
            values = influence_per_image(result, moments.absent, moments.present, *moments.samples)
        if values is None:
            return None
        return tuple(None if v is None else v.cpu().numpy() for v in values)

    # ------------------------------------------------------------------ 3. test decisions
    def decide(self, template: torch.Tensor, *, level: float, interval: str) -> dict[str, Any]:
        """The decision variables of every test image and their summary: ``{"t_absent",
        "t_present", "summary"}`` (:class:`~torchstereo.stats.roc.AUCResult`)."""
        from torchstereo.images.decision import decision_variables
        from torchstereo.stats.roc import summarize_decisions

        t = decision_variables(self.observer, template, seed=self.seed, batch_size=self.batch_size)
        summary = summarize_decisions(
            t["absent"], t["present"], level=level, interval=interval, seed=self.seed
        )
        return {"t_absent": t["absent"], "t_present": t["present"], "summary": summary}


def plain_attrs(attrs: dict[str, Any]) -> dict[str, Any]:
    """Attributes as ``results.h5`` stores and reads them back: ``None`` as NaN, NumPy and
    0-d torch scalars as Python numbers, everything else as it is."""
    out = {}
    for key, value in attrs.items():
        if value is None:
            value = float("nan")
        elif isinstance(value, torch.Tensor) and value.ndim == 0:
            value = value.item()
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out

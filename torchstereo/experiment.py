"""The experiment: one observer's moments, its estimate, and its test decisions.

See docs/design.md, Observers on given images.

``Experiment(point)`` runs the statistics of one built grid point (an
:class:`~torchstereo.observer.Observer` and an :class:`~torchstereo.config.EstimatorSpec`,
checked by :func:`~torchstereo.engine.grid.check_points`). Both front doors call it:

1. :meth:`Experiment.moments`: the float64 moments of each class of training images
   (:class:`~torchstereo.stats.CovarianceAccumulator`) and the readout vectors of the first
   ``estimator.interval_sample`` images of each class for the valid interval, each class with
   its own number of images, from the streaming loop of a run run in memory
   (:class:`~torchstereo.engine.loop.StreamingLoop` without a run folder). A run of the
   command line streams the same loop on Lightning Fabric, with checkpoints, and hands its
   moments on (:class:`~torchstereo.engine.loop.StreamedPass`);
2. :meth:`Experiment.estimate`: the estimator on those moments (docs/design.md, Statistics 2–3
   and 9) and :meth:`Experiment.influence`, the per-image influence values that pair it with
   another estimate;
3. :meth:`Experiment.decide`: the template ``w = K⁺Δ`` on every test image, ``t = wᵀv``, and
   the empirical AUC with its interval (:func:`torchstereo.stats.summarize_decisions`).

The batches, their order and the accumulators are one loop's, so ``observe()`` and ``run(cfg)``
on the same images give the same moments bit for bit and the same estimate. The sinks differ:
``observe()`` keeps everything in memory; a run writes its folder (checkpoints, the lock,
TensorBoard, ``results.h5``, the log lines; :func:`torchstereo.engine.worker.finish_point`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchstereo.engine.points import Moments

__all__ = ["Experiment", "Moments"]


class Experiment:
    """The statistics of one built grid point, in memory.

    Args:
        point: a :class:`~torchstereo.engine.grid.GridPoint` (observer, estimator, settings).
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
        where the source holds fewer), and the readout sample of the interval: the streaming
        loop of a run, in memory (no checkpoints, no logs)."""
        from torchstereo.engine.estimate import sample_rows
        from torchstereo.engine.loop import StreamingLoop
        from torchstereo.engine.single import SingleProcess

        if self.observer.needs_training:
            self.train()
        n = max(self.class_sizes(n_images).values())
        settings = self.point.settings.replace(
            n_images=n, seed=self.seed, batch_size=self.batch_size, samples_to_save=0,
            log_every=0, report_at=(), paired_blocks=0, jackknife_blocks=0, progress=False,
            tensorboard=False,
        )  # fmt: skip
        loop = StreamingLoop(
            SingleProcess.on(self.observer.device), [self.point], settings, None,
            run_fingerprint="", sample_rows=sample_rows([self.point], n),
        )  # fmt: skip
        return loop.run().moments_of(self.point)

    def train(self) -> None:
        """Fit a two-stage readout (the msCHO slice templates) from first-stage moments on its
        own training images, with the loop in memory, as a run's training pass does
        (:func:`torchstereo.engine.training.fit_streamed`)."""
        from torchstereo.engine.single import SingleProcess
        from torchstereo.engine.training import fit_streamed

        fit_streamed(SingleProcess.on(self.observer.device), self.point, None)

    # ------------------------------------------------------------------ 2. estimate
    def estimate(self, moments: Moments):
        """The final estimate and its valid interval (an
        :class:`~torchstereo.stats.SNRResult`)."""
        from torchstereo.engine.estimate import estimate

        samples = moments.samples if moments.absent_sample is not None else None
        with self._small_on_one_thread():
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
        with self._small_on_one_thread():
            values = influence_per_image(result, moments.absent, moments.present, *moments.samples)
        if values is None:
            return None
        return tuple(None if v is None else v.cpu().numpy() for v in values)

    def _small_on_one_thread(self):
        """The estimate's factorisations on one CPU thread up to the size where the Hotelling
        form runs on one (:data:`torchstereo.stats.hotelling.SMALL_FACTOR_P`): with two
        threads on a machine another process keeps busy, the threads wait on each other at
        every barrier, and a fixed count keeps the numbers independent of the load."""
        from torchstereo.stats.hotelling import SMALL_FACTOR_P
        from torchstereo.stats.threads import one_thread

        small = self.observer.p_accumulated <= SMALL_FACTOR_P
        return one_thread(self.observer.device.type == "cpu" and small)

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

"""The ``convergence`` part of ``speed-vs-error``: SNR, exact interval and error against the
number of images per class and the wall time of the streaming loop."""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from torchstereo.bench._common import markdown
from torchstereo.bench.sve_pipeline import experiment_point
from torchstereo.stats import (
    CovarianceAccumulator,
    min_images,
    snr_known_difference,
    snr_unknown_means,
)

#: Fractions of the largest N at which the convergence part evaluates the estimate (1,000,
#: 1,500, 2,000, 3,000, 5,000, 7,500, 10,000, 15,000, 20,000 and 30,000 of 30,000).
CHECKPOINT_FRACTIONS = (1 / 30, 1 / 20, 1 / 15, 1 / 10, 1 / 6, 1 / 4, 1 / 3, 1 / 2, 2 / 3, 1)

#: The observers studied and the experiment configuration each is built from.
OBSERVERS = {
    "Ideal2D_E": "experiment=ideal2d_convergence",
    "Stereo_V": "experiment=stereo_v_white",
}

#: Images per class rendered per streaming step.
CHUNK = 500


@dataclass
class _Study:
    """One observer (an experiment's grid point: Observer and estimator) and its seed; for a
    signal added to the views, Δ and the truth ‖Δ‖/σ are known in closed form (white noise)."""

    point: object
    seed: int
    delta: Tensor | None = None
    truth: float | None = None

    @classmethod
    def build(cls, name: str, experiment: str, args: argparse.Namespace) -> _Study:
        cfg, point = experiment_point(
            name, experiment, size=args.size, n_images=args.convergence_images, seed=args.seed
        )
        study = cls(point=point, seed=cfg.seed)
        observer = point.observer
        if observer.signal.space == "image":
            study.delta = observer.delta()
            variance = observer.white_data_variance  # white: K = σ² I
            study.truth = float(study.delta.norm()) / variance**0.5
        return study

    @property
    def p(self) -> int:
        return self.point.observer.p_accumulated

    @property
    def classes(self):
        return self.point.estimator.classes

    def update(self, accs: dict[str, CovarianceAccumulator], index: Tensor) -> None:
        """The images ``index`` of every class the estimator needs into its accumulator."""
        for c in self.classes:
            accs[c].update(self.point.observer(index, seed=self.seed, cls=c))

    def estimate(self, accs: dict[str, CovarianceAccumulator]):
        spec = self.point.estimator
        if spec.name == "unknown_means":
            return snr_unknown_means(accs["absent"], accs["present"], spec.level, pinv=spec.pinv)
        return snr_known_difference(self.delta, accs["absent"], None, spec.level, pinv=spec.pinv)


def convergence_part(args: argparse.Namespace) -> dict[str, list[dict]]:
    """One streaming pass per observer, estimating at :data:`CHECKPOINT_FRACTIONS` of N."""
    n_max = args.convergence_images
    results = {}
    for name, experiment in OBSERVERS.items():
        study = _Study.build(name, experiment, args)
        rows = _stream(study, _checkpoints(study, n_max))
        reference = study.truth if study.truth is not None else rows[-1]["snr"]
        for row in rows:
            row["error"] = row["snr"] - reference
            row["half_width_rel"] = (row["ci_high"] - row["ci_low"]) / (2 * reference)
        results[name] = dict(
            rows=rows,
            truth=study.truth,
            reference=reference,
            p=study.p,
            estimator=study.point.estimator.name,
            classes=len(study.classes),
        )
        _print_table(name, experiment, n_max, results[name])
    return results


def _checkpoints(study: _Study, n_max: int) -> list[int]:
    """The images per class at which to estimate: the fractions of ``n_max`` that reach the
    images the covariance estimate needs (p bounds the rank), and ``n_max`` itself."""
    need = min_images(study.point.estimator.name, study.p)
    per_class_min = math.ceil(need / len(study.classes))
    counts = {round(f * n_max) for f in CHECKPOINT_FRACTIONS}
    return sorted({c for c in counts if c >= per_class_min} | {n_max})


def _stream(study: _Study, checkpoints: list[int]) -> list[dict]:
    """One pass over the images, estimating at each checkpoint; the wall time of the loop is
    counted apart from that of the estimates."""
    accs = {c: CovarianceAccumulator(study.p) for c in study.classes}
    rows, loop_s, done = [], 0.0, 0
    for target in checkpoints:
        t0 = time.perf_counter()
        while done < target:
            index = torch.arange(done, min(done + CHUNK, target))
            study.update(accs, index)
            done = int(index[-1]) + 1
        loop_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        est = study.estimate(accs)
        rows.append(
            dict(
                n=target,
                snr=est.snr,
                ci_low=est.ci_low,
                ci_high=est.ci_high,
                rank=est.rank,
                wall_s=loop_s,
                estimate_s=time.perf_counter() - t0,
            )
        )
    return rows


def _print_table(name: str, experiment: str, n_max: int, result: dict) -> None:
    truth, reference = result["truth"], result["reference"]
    what = (
        f"truth ‖s‖/σ = {truth:.4f}"
        if truth is not None
        else (f"reference: the estimate at N = {n_max}, {reference:.4f}")
    )
    print(f"convergence, {name} ({experiment}, p = {result['p']}, {result['estimator']}; {what})")
    table = [
        [
            f"{r['n']:,}",
            f"{r['snr']:.4f}",
            f"[{r['ci_low']:.4f}, {r['ci_high']:.4f}]",
            f"{r['half_width_rel']:.2%}",
            f"{r['error']:+.4f}",
            f"{r['wall_s']:.1f}",
            f"{r['estimate_s']:.2f}",
        ]
        for r in result["rows"]
    ]
    columns = [
        "N per class",
        "SNR",
        "95% CI",
        "CI half-width / ref",
        "SNR − ref",
        "loop wall s",
        "estimate s",
    ]
    print(markdown(columns, table))

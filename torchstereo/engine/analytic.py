"""Analytic observers (Ideal2D_T): Δ and K known through a linear chain, nothing sampled."""

from __future__ import annotations

import dataclasses
import time

import torch

from torchstereo.engine import outputs
from torchstereo.io.results import COVARIANCE_MAX_P
from torchstereo.io.tensorboard import RunLogger
from torchstereo.settings import RunSettings


def run_analytic(
    point, settings: RunSettings, swept: dict[str, str] | None = None
) -> outputs.RunResult:
    """SNR = sqrt(Δᵀ K⁺ Δ) (docs/design.md, Statistics 1) for one point, written out
    (``settings``: the run's, of which TensorBoard is read; ``swept``: the other keys its log
    line names)."""
    from torchstereo.stats import kprime_stereo, snr_theoretical

    observer = point.observer
    if observer.needs_training:
        from torchstereo.engine.training import fit_analytic

        fit_analytic(point)
    start = time.perf_counter()
    delta = observer.delta().cpu()
    variance = observer.white_data_variance
    covariance = None
    if variance is not None and observer.p > COVARIANCE_MAX_P:
        # K = σ² I: SNR² = ΔᵀΔ/σ² without forming a p × p matrix (Ideal3D at full size).
        reduced = snr_theoretical(delta.norm().reshape(1), torch.full((1, 1), variance))
        result = dataclasses.replace(
            reduced,
            rank=observer.p,
            rank_structural=observer.p,
            p=observer.p,
            delta=delta,
            template=delta / variance,
        )
    else:
        covariance = observer.covariance().cpu()
        result = point.estimator.build().estimate(delta=delta, covariance=covariance)
    seconds = time.perf_counter() - start
    kprime = None
    if covariance is not None and observer.channels is None:
        width, height = observer.image_shape[1], observer.image_shape[0]
        kprime = kprime_stereo(covariance, width, height, observer.views)
    datasets = {"signal": delta, "template": result.template, "covariance": covariance}
    datasets["kprime"] = kprime
    if observer.slice_templates is not None:
        datasets["slice_templates"] = observer.slice_templates
    timing = {"estimate_s": seconds, "total_s": seconds}
    path = outputs.write_point(point, result, datasets=datasets, timing=timing)
    outputs.log_result(outputs.point_label(point.cfg, swept), result, estimate_s=seconds)
    with RunLogger(point.out / "tensorboard", enabled=bool(settings.tensorboard)) as logger:
        logger.snr(result, 0)
        outputs.log_tensorboard(logger, point, result, datasets)
    return outputs.RunResult(path=path, snr=outputs.snr_attrs(result), timing=timing)

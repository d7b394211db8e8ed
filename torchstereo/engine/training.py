"""Template training of the two-stage volumetric CHOs (msCHO_a/b of Platiša et al. 2011).

Stage 1 is the same 2D LG channels on every slice. Its moments come from ``channels.n_train``
images per class drawn from the training streams (independent of the images that measure the
SNR), or from the analytic moments with ``estimator=theoretical``. The slice templates
``w_z = K_zz⁺Δ_z`` (or the central slice's for every slice) then make the final stage, in
memory: the run's configuration is unchanged, and the templates are stored in its results.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchstereo.config import ConfigError, instantiate_node

log = logging.getLogger("torchstereo")


def training_config(cfg: DictConfig) -> DictConfig:
    """The settings of the training pass: ``n_train`` images per class, no paired blocks or
    report points, Δ estimated from the classes unless the moments are analytic."""
    train = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    train.n_images = int(instantiate_node(cfg.channels).n_train)
    train.paired_blocks = 0
    train.report_at = None
    if train.estimator.name != "theoretical":
        train.estimator.name = "unknown_means"
    return train


def training_point(point: Any):
    """The GridPoint of ``point``'s training pass, checked like a run."""
    from torchstereo.engine import checks
    from torchstereo.engine.points import GridPoint

    cfg = training_config(point.cfg)
    observer = point.observer.training_observer()
    estimator = instantiate_node(cfg.estimator)
    try:
        checks.check_point(checks.check_counts(cfg), observer, estimator)
    except ConfigError as error:
        design = point.cfg.channels.design
        raise ConfigError(
            f"training the {design} slice templates on channels.n_train = {cfg.n_images} images "
            f"per class: {error}"
        ) from error
    return GridPoint("", cfg, observer, estimator, point.out)


def fit_analytic(point: Any) -> None:
    """Fit ``point``'s readout from the analytic first-stage moments."""
    train = training_point(point)
    delta, covariance = train.observer.delta(), train.observer.covariance()
    point.observer.fit_readout(delta, covariance, pinv=train.estimator.pinv)


def fit_streamed(fabric: Any, point: Any, out: Path | None) -> None:
    """Fit ``point``'s readout from first-stage moments streamed on the training images
    (checkpointed as ``train-rank<r>.pt``, so an interrupted training resumes too; ``out``
    ``None``: in memory, with no checkpoint)."""
    from torchstereo.engine.loop import TRAINING_PASS, StreamingLoop
    from torchstereo.settings import RunSettings
    from torchstereo.stats.estimators import pooled_covariance
    from torchstereo.stats.moments import mean_difference

    train = training_point(point)
    train.observer.to(fabric.device)
    if fabric.global_rank == 0:
        log.info("fitting the slice templates on %d images per class", train.cfg.n_images)
    loop = StreamingLoop(
        fabric, [train], RunSettings.from_config(train.cfg), out,
        run_fingerprint=train.fingerprint, kind=TRAINING_PASS,
    )  # fmt: skip
    moments = loop.run().moments_of(train)
    absent, present = moments.absent, moments.present
    delta = mean_difference(absent, present)
    covariance = pooled_covariance(absent, present)
    point.observer.fit_readout(delta, covariance, pinv=train.estimator.pinv)

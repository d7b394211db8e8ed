"""Template training of the two-stage volumetric CHOs (msCHO_a/b of Platiša et al. 2011).

Stage 1 is the same 2D LG channels on every slice. Its moments come from ``channels.n_train``
images per class drawn from the training streams (independent of the images that measure the
SNR), or from the analytic moments with ``estimator=theoretical``. The slice templates
``w_z = K_zz⁺Δ_z`` (or the central slice's for every slice) then make the final stage, in
memory: the run's configuration is unchanged, and the templates are stored in its results.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchstereo.config import ConfigError, instantiate_node

log = logging.getLogger("torchstereo")


def training_config(cfg: DictConfig) -> DictConfig:
    """The configuration of the training pass (what its checkpoints are fingerprinted by):
    ``n_train`` images per class, no paired blocks or report points, Δ estimated from the
    classes unless the moments are analytic."""
    train = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    train.n_images = int(instantiate_node(cfg.channels).n_train)
    train.paired_blocks = 0
    train.report_at = None
    if train.estimator.name != "theoretical":
        train.estimator.name = "unknown_means"
    return train


def training_point(point: Any):
    """The GridPoint of ``point``'s training pass, checked like a run: the settings of
    :func:`training_config` made from ``point``'s typed settings and readout spec."""
    from torchstereo.engine import checks
    from torchstereo.engine.points import GridPoint

    spec = point.observer.readout_spec
    settings = point.settings.replace(n_images=int(spec.n_train), paired_blocks=0, report_at=())
    estimator = point.estimator
    if estimator.name != "theoretical":
        estimator = dataclasses.replace(estimator, name="unknown_means")
    observer = point.observer.training_observer()
    try:
        checks.check_point(settings, observer, estimator)
    except ConfigError as error:
        raise ConfigError(
            f"training the {spec.design} slice templates on channels.n_train = "
            f"{settings.n_images} images per class: {error}"
        ) from error
    cfg = None if point.cfg is None else training_config(point.cfg)
    return GridPoint("", cfg, observer, estimator, point.out, settings, point.beta)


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
    from torchstereo.stats.estimators import pooled_covariance
    from torchstereo.stats.moments import mean_difference

    train = training_point(point)
    train.observer.to(fabric.device)
    if fabric.global_rank == 0:
        log.info("fitting the slice templates on %d images per class", train.settings.n_images)
    loop = StreamingLoop(
        fabric, [train], train.settings, out,
        run_fingerprint=train.fingerprint, kind=TRAINING_PASS,
    )  # fmt: skip
    moments = loop.run().moments_of(train)
    absent, present = moments.absent, moments.present
    delta = mean_difference(absent, present)
    covariance = pooled_covariance(absent, present)
    point.observer.fit_readout(delta, covariance, pinv=train.estimator.pinv)

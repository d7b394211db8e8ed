"""The points of a run: one, or a β × a′ grid computed in one pass over the images."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from torchstereo.config import ConfigError, instantiate_node
from torchstereo.engine import checks
from torchstereo.engine.memory import check_memory_budget
from torchstereo.engine.points import GridPoint
from torchstereo.observer import Observer


def sweep_configs(cfg: DictConfig) -> list[tuple[str, DictConfig]]:
    """The (name, config) of every point of ``cfg.sweep`` (β × a′), or ``[("", cfg)]``.

    A point's config is the run's with ``render.beta`` and ``signal.amplitude`` set and no sweep,
    so its numbers and fingerprint are those of the equivalent single run.
    """
    sweep = cfg.get("sweep")
    if not sweep:
        return [("", cfg)]
    unknown = set(sweep) - {"beta", "amplitude"}
    if unknown:
        raise ConfigError(f"sweep may list beta and amplitude only, got {sorted(unknown)}")
    betas = list(sweep.get("beta") or [cfg.render.beta])
    amplitudes = list(sweep.get("amplitude") or [cfg.signal.amplitude])
    points = []
    for beta in betas:
        for amplitude in amplitudes:
            point = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
            point.sweep = None
            point.render.beta = float(beta)
            point.signal.amplitude = float(amplitude)
            points.append((f"beta={float(beta):g},amplitude={float(amplitude):g}", point))
    return points


def build_points(
    cfg: DictConfig, out: Path | None = None, *, stages: dict | None = None
) -> list[GridPoint]:
    """Every point of the run, checked, each Observer built once (``out``: the run folder).

    The points share one background, one display and one renderer per stereo angle, so a
    β × a′ grid builds as many ray plans as it has angles. ``stages`` gives built stages
    (``background``, ``signal``, ``display``, a fitted ``channels`` readout) instead of the
    config's. ``n_images: null`` takes
    every image a finite source holds per class.
    """
    out = Path("outputs") / str(cfg.observer.name) if out is None else Path(out)
    stages = dict(stages or {})
    if cfg.get("n_images") is None:
        background = stages.get("background") or instantiate_node(cfg.background)
        stages["background"] = background
        if background.n_per_stream is None:
            raise ConfigError("n_images must be an integer >= 2 (null only for stored images)")
        with open_dict(cfg):
            cfg.n_images = int(background.n_per_stream)
    settings = checks.check_counts(cfg)
    named = sweep_configs(cfg)
    first = named[0][1]
    try:
        shared = {
            "background": stages.get("background") or instantiate_node(first.background),
            "display": stages.get("display") or instantiate_node(first.display),
        }
    except ValueError as error:  # a stage's own check of its arguments: one line, as config
        raise ConfigError(str(error)) from None
    for stage in ("signal", "channels"):
        if stage in stages:
            shared[stage] = stages[stage]
    renderers: dict[float, object] = {}
    points = []
    for name, point_cfg in named:
        beta = float(point_cfg.render.get("beta", 0.0))
        try:
            observer = Observer.from_config(point_cfg, renderer=renderers.get(beta), **shared)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        renderers.setdefault(beta, observer.renderer)
        estimator = instantiate_node(point_cfg.estimator)
        checks.check_point(settings, observer, estimator)
        folder = out / name if name else out
        points.append(GridPoint(name, point_cfg, observer, estimator, folder, settings, beta))
    check_points(settings, points)
    return points


def check_points(settings, points: list[GridPoint]) -> None:
    """What every built run checks before its first image, whichever front door built it:
    one configuration for a two-stage design, its training pass, the memory budget of every
    buffer of every point, and then (the sizes passed) every given image read once."""
    if points[0].observer.needs_training and len(points) > 1:
        raise ConfigError(
            "a two-stage channels.design fits its templates for one configuration; run the "
            "points as a Hydra multirun (-m) instead of a sweep"
        )
    if points[0].observer.needs_training:
        from torchstereo.engine.training import training_point

        training_point(points[0])  # checked now, built again (cheaply) by the rank that trains
    check_memory_budget(settings, points)  # every buffer of every point
    background = points[0].observer.background
    if getattr(background, "scanned", True) is False:  # given images: read once the sizes pass
        try:
            background.scan()
        except ValueError as error:
            raise ConfigError(str(error)) from None

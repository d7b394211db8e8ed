"""What a finished point leaves in its run folder: results.h5, TensorBoard and one log line."""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchstereo.config import is_non_semantic, semantic_container
from torchstereo.io.results import COVARIANCE_MAX_P, RENAMED, flat_decision, write_results
from torchstereo.io.tensorboard import RunLogger
from torchstereo.version import __version__
from torchstereo.volumes.base import has_part

log = logging.getLogger("torchstereo")


@dataclass
class RunResult:
    """What a run produced: the ``/snr`` attributes, timings and the results file's path."""

    path: Path
    snr: dict[str, Any]
    timing: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        return self.snr[key]


def fingerprint(cfg: DictConfig, content: str | None = None) -> str:
    """Hash of everything that determines the numbers: the configuration without the keys
    that only change how a run is executed or logged, and the ``content`` fingerprint of the
    data it reads (a user file's bytes, so that changed data are never read back as the old
    result)."""
    container = semantic_container(cfg)
    text = OmegaConf.to_yaml(OmegaConf.create(container), sort_keys=True)
    if content is not None:
        text += f"\ncontent: {content}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def sweep_result(out: Path, outputs: list[RunResult]) -> RunResult:
    """A sweep's summary: per-point SNRs keyed by point folder, the folder as its path."""
    snr = {result.path.parent.name: result.snr for result in outputs}
    return RunResult(path=out, snr=snr, timing=outputs[0].timing)


def snr_attrs(result) -> dict[str, Any]:
    """The ``/snr`` attributes; ``gamma`` is stored as NaN where the estimator defines none.

    The estimator's ``auc`` and its interval, Φ(SNR/√2) of the training estimate, are stored
    as ``auc_from_snr``, ``auc_from_snr_ci_low`` and ``auc_from_snr_ci_high``: ``auc`` names only
    the empirical AUC of test images (docs/design.md, Results file)."""
    renamed = RENAMED["snr"]
    attrs = {"gamma": None, **result.attrs()}
    return {renamed.get(key, key): value for key, value in attrs.items()}


def expand_identical_views(observer, result):
    """Report a result computed on one of V identical views for the full stereo vector.

    With L = [x, x, …] the covariance is J ⊗ K (J all-ones V × V), whose non-zero eigenvalues are
    V·λ(K) with the same eigenvectors tiled, so T = ΔᵀK_L⁺Δ, the rank r and every estimator and
    interval (which depend on r, not p) are unchanged; only p, Δ and the template K_L⁺Δ = w/V
    (tiled) are restated for the full vector.
    """
    if not observer.views_identical:
        return result
    tile = observer.views
    return dataclasses.replace(
        result,
        p=observer.p,
        delta=result.delta.repeat(tile),
        template=result.template.repeat(tile) / tile,
    )


def sampled_datasets(point, absent, present, result, samples: dict) -> dict[str, Any]:
    """The arrays of ``results.h5`` for one sampled point, for the full vector (all views)."""
    from torchstereo.stats import kprime_stereo

    observer = point.observer
    tile = observer.views // observer.accumulated_views
    out: dict[str, Any] = {"signal": result.delta, "template": result.template}
    out["mean_absent"] = absent.mean.repeat(tile)
    if present is not None:
        out["mean_present"] = present.mean.repeat(tile)
    covariance = point.estimator.build().covariance(absent, present)
    if tile > 1:
        covariance = covariance.repeat(tile, tile)
    out["covariance"] = covariance if covariance.shape[0] <= COVARIANCE_MAX_P else None
    if observer.channels is None:  # K′ is a map of pixel offsets; channel outputs have none
        width, height = observer.image_shape[1], observer.image_shape[0]
        out["kprime"] = kprime_stereo(covariance, width, height, observer.views)
    for name, views in samples.items():
        if views is not None:
            out[f"samples/{name}"] = views
    if observer.slice_templates is not None:
        out["slice_templates"] = observer.slice_templates
    out.update(image_space(observer, result.template))
    return out


#: Largest channel matrix (values) that results.h5 keeps, as for the covariance.
CHANNEL_MATRIX_MAX = COVARIANCE_MAX_P**2


def image_space(observer, template) -> dict[str, Any]:
    """``template_image`` (the template in image space, U w or w, ``(views, H, W)``) and,
    with channels, ``channel_matrix`` U, for results.h5 (U only up to
    :data:`CHANNEL_MATRIX_MAX` values)."""
    out: dict[str, Any] = {}
    u = observer.channel_matrix()
    if observer.channels is not None and u is None:
        return out
    if u is not None and u.numel() > CHANNEL_MATRIX_MAX:
        return out
    out["template_image"] = observer.template_image(template)
    if u is not None:
        out["channel_matrix"] = u
    return out


def provenance(observer) -> dict[str, str]:
    """Where and how a result was made: the checkout's git commit (empty outside one), the
    library versions, the device, the host, the UTC date and the command line."""
    import datetime
    import platform
    import subprocess
    import sys

    import h5py
    import numpy
    import scipy
    import torch

    commit = ""
    checkout = Path(__file__).resolve().parent.parent.parent  # torchstereo/engine/outputs.py
    if (checkout / ".git").exists():
        try:
            commit = subprocess.run(
                ["git", "-C", str(checkout), "rev-parse", "HEAD"],
                capture_output=True, text=True, timeout=10, check=True,
            ).stdout.strip()  # fmt: skip
        except (OSError, subprocess.SubprocessError):
            commit = ""
    facts = {
        "git_commit": commit,
        "torch_version": torch.__version__,
        "numpy_version": numpy.__version__,
        "scipy_version": scipy.__version__,
        "h5py_version": h5py.__version__,
        "python_version": platform.python_version(),
        "device": str(observer.device),
        "host": platform.node(),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command_line": " ".join(sys.argv),
    }
    return {key: str(value) for key, value in facts.items()}  # plain str: HDF5 attributes


def write_point(point, result, *, datasets, timing, groups=None) -> Path:
    """``results.h5`` of one point (written atomically), with its provenance."""
    root = {
        "config": OmegaConf.to_yaml(point.cfg, resolve=True),
        "torchstereo_version": __version__,
        "observer": point.observer.name,
        "seed": int(point.settings.seed),
        "fingerprint": point.fingerprint,
        **provenance(point.observer),
    }
    return write_results(
        point.out / "results.h5",
        root_attrs=root,
        snr=snr_attrs(result),
        datasets=datasets,
        timing=timing,
        groups=groups,
    )


def log_tensorboard(logger: RunLogger, point, result, datasets, decision=None) -> None:
    """Sample views, Δ, K′ and the hparams of one finished point.

    The hparams metrics are the SNR with its intervals and ``auc_from_snr`` (Φ(SNR/√2)) with
    its interval; for given images also the test images' empirical ``auc`` with its interval
    and ``snr_test``, also logged as the scalars ``decision/…``. ``decision`` is the
    ``/decision`` attributes; ``None``: read from the point's results.h5 when the point has
    test images."""
    for name in ("absent", "present"):
        views = datasets.get(f"samples/{name}")
        if views is not None:
            logger.views(f"samples/{name}", views[0])
    if point.observer.channels is None:
        width = point.observer.image_shape[1]
        logger.heatmap("signal/delta", result.delta.reshape(-1, width).float())
    if datasets.get("kprime") is not None:
        logger.heatmap("covariance/kprime", datasets["kprime"])
    metrics = {
        "hparam/snr": result.snr,
        "hparam/ci_low": result.ci_low,
        "hparam/ci_high": result.ci_high,
        "hparam/ci_exact_low": result.ci_exact_low,
        "hparam/ci_exact_high": result.ci_exact_high,
        "hparam/auc_from_snr": result.auc,
        "hparam/auc_from_snr_ci_low": result.auc_ci_low,
        "hparam/auc_from_snr_ci_high": result.auc_ci_high,
    }
    if decision is None and has_part(point.observer.background, "test"):
        decision = stored_decision(point.out / "results.h5")
    if decision:
        tested = flat_decision(decision)
        logger.scalars({f"decision/{key}": value for key, value in tested.items()}, step=0)
        metrics.update({f"hparam/{key}": value for key, value in tested.items()})
    logger.hparams(hparams(point.cfg), metrics)


def stored_decision(path: Path) -> dict[str, Any]:
    """The ``/decision`` attributes of a results file just written ({} without the group)."""
    import h5py

    with h5py.File(path, "r") as handle:
        group = handle.get("decision")
        return {} if group is None else dict(group.attrs)


def hparams(cfg: DictConfig) -> dict[str, Any]:
    """Every key that decides the numbers (the fingerprint's), flattened to dotted names, so
    that the runs of any sweep differ in the TensorBoard hparams table by the keys they vary."""
    from torchstereo.io.tensorboard import flat_hparams

    return flat_hparams(semantic_container(cfg))


#: Always named in a point's label; other keys join them when a sweep varies them.
LABEL_KEYS = ("background", "render.beta", "signal.amplitude")


def point_label(cfg: DictConfig, extra: dict[str, str] | None = None) -> str:
    """Which point a result belongs to: observer, background, β, a′, and ``extra`` (the other
    keys the command line's sweep sets, :func:`swept_keys`), e.g.
    ``Stereo_V [background=WhiteNoise, beta=10, amplitude=0.07, display.bits=4]``."""
    parts = [f"background={str(cfg.background.get('_target_', '?')).rsplit('.', 1)[-1]}"]
    if "beta" in cfg.render:
        parts.append(f"beta={float(cfg.render.beta):g}")
    if "amplitude" in cfg.signal:
        parts.append(f"amplitude={float(cfg.signal.amplitude):g}")
    parts += [f"{key}={value}" for key, value in (extra or {}).items()]
    return f"{cfg.observer.name} [{', '.join(parts)}]"


def swept_keys() -> dict[str, str]:
    """The overrides of this command-line job that are neither named in every label nor
    execution settings (a ``-m`` sweep's varied keys among them); empty outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return {}
    kept = {}
    for override in HydraConfig.get().overrides.task:
        key, _, value = str(override).partition("=")
        key = key.lstrip("+~")
        top = key.split(".", 1)[0]
        if key in LABEL_KEYS or is_non_semantic(key) or top in ("hydra", "experiment"):
            continue
        kept[key] = value
    return kept


#: Above this ratio of the valid SE to the exact one, the SNR line says that the exact
#: (Gaussian) interval would mislead.
MISLEADING_SE_RATIO = 1.2


def snr_text(snr: dict[str, Any]) -> str:
    """``SNR = …, 95% interval […] (method), rank r of p = …, <name> estimator`` of ``/snr``
    attributes, with the exact interval and the decision variable's shape where the interval
    was rescaled for non-Gaussian images, and why an interval of a sampled estimator is [0, 0]
    when it is."""
    method = snr.get("ci_method", "exact")
    text = (
        f"SNR = {snr['snr']:.4f}, {100 * snr['level']:g}% interval [{snr['ci_low']:.4f}, "
        f"{snr['ci_high']:.4f}] ({method}), rank {snr['rank']} of p = {snr['p']}, "
        f"{snr['estimator']} estimator"
    )
    ratio = snr.get("se_ratio", math.nan)
    if math.isfinite(ratio):
        kurtosis = [snr.get(f"kurtosis_{c}", math.nan) for c in ("absent", "present")]
        shape = "/".join(f"{k:.2f}" for k in kurtosis if math.isfinite(k))
        text += (
            f"; exact interval [{snr['ci_exact_low']:.4f}, {snr['ci_exact_high']:.4f}], "
            f"valid/exact SE {ratio:.3f}, excess kurtosis of wᵀg {shape} (absent/present)"
        )
    if snr["estimator"] != "theoretical" and snr["ci_high"] == 0.0:
        tail = 100 * (1 - snr["level"]) / 2
        text += (
            f" (the interval is [0, 0]: the statistic lies below its {tail:g}% point at SNR = 0, "
            f"so no SNR ≥ 0 fits these images at this level; when the SNR is 0 that happens in "
            f"{tail:g}% of runs)"
        )
    return text


def log_result(
    label: str,
    result,
    *,
    estimate_s: float,
    images: int = 0,
    loop_s: float | None = None,
    wall_s: float | None = None,
) -> None:
    """The SNR line of one point: its label (:func:`point_label`), the SNR with its interval
    and rank, the estimate's seconds, and for a sampled run the throughput: images of both
    classes per second of wall time (from the start of the streaming pass to the end of this
    estimate), and the same images per second of the streaming loop alone."""
    rate = ""
    if images and wall_s:
        rate = f"; {images:,} images in {wall_s:.1f} s wall, {images / wall_s:,.0f} images/s"
        if loop_s:
            rate += f" (loop only: {images / loop_s:,.0f} images/s)"
    log.info("%s: %s; estimate %.1f s%s", label, snr_text(result.attrs()), estimate_s, rate)
    warn_misleading(label, result.attrs())


def warn_misleading(label: str, snr: dict[str, Any]) -> None:
    """One line when the exact interval would be too narrow by more than
    :data:`MISLEADING_SE_RATIO` for these images (and say whether it is the one reported)."""
    ratio = snr.get("se_ratio", math.nan)
    if not ratio > MISLEADING_SE_RATIO:
        return
    if snr.get("ci_method") == "exact":
        what = "the interval reported IS the exact one (estimator.interval=exact): too narrow"
    else:
        what = f"the interval reported is the {snr.get('ci_method')} one"
    log.warning(
        "%s: these images are not Gaussian: the exact interval's SE is %.2f× too small "
        "(excess kurtosis of the decision variable %.2f absent, %.2f present); %s",
        label, ratio, snr.get("kurtosis_absent", math.nan),
        snr.get("kurtosis_present", math.nan), what,
    )  # fmt: skip


def log_estimates_done(points: int, seconds: float) -> None:
    """The end of the estimate phase that the loop announced when the images were streamed."""
    log.info("%d point%s estimated and written in %.1f s", points, "s"[: points != 1], seconds)


def log_stored(label: str, path: Path, snr: dict[str, Any]) -> None:
    """The SNR line of a finished point read back from its results file."""
    log.info("%s: %s (read back from %s)", label, snr_text(snr), path)


def log_files() -> list[str]:
    """The files the root logger writes (Hydra's job log), for ranks started in new processes."""
    handlers = logging.getLogger().handlers
    return [h.baseFilename for h in handlers if isinstance(h, logging.FileHandler)]


def attach_logs(files: list[str], rank: int) -> None:
    """In a spawned rank 0, log to the parent's files and to stderr as the parent does: a new
    process starts without the handlers Hydra set up, and the SNR line would be lost."""
    root = logging.getLogger()
    if rank != 0 or root.handlers:
        return
    form = logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    for handler in [logging.StreamHandler(), *(logging.FileHandler(f) for f in files)]:
        handler.setFormatter(form)
        root.addHandler(handler)
    root.setLevel(logging.INFO)

"""``run(cfg)``: one observer experiment, end to end (paper Fig. 4 in one process group).

config ─► volumes (b, s) ─► S (render) ─► T (display) ─► streaming moments ─► estimator ─► results

The same function backs the command line (``python -m torchstereo``), notebooks and tests.
Lightning Fabric launches the ranks (``fabric`` config group); each rank generates, renders and
accumulates its share of the image indices, and the float64 moments are merged exactly on every
rank in rank order (:meth:`CovarianceAccumulator.sync`), so the result does not depend on the
number of processes or the batch size beyond round-off. Images are streamed, never all held.

Resume: each rank checkpoints its accumulators every ``checkpoint_every`` batches (and on
Ctrl-C) atomically under ``<run dir>/checkpoints``; a restart in the same run folder with the same
configuration continues from there and ends with bit-identical moments. A run folder that already
holds a complete ``results.h5`` is returned as it is unless ``force=true``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

import torchstereo
from torchstereo.config import TRAINING_STREAMS, ConfigError, EstimatorSpec, PlatisaSpec, SignalSpec
from torchstereo.io.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from torchstereo.io.results import COVARIANCE_MAX_P, is_complete, read_results, write_results
from torchstereo.io.tensorboard import RunLogger

log = logging.getLogger("torchstereo")

CLASS_STREAMS = {"absent": 0, "present": 1}
# Keys that change how a run is executed or logged, not what it computes.
_NON_SEMANTIC_KEYS = ("force", "resume", "tensorboard", "output_dir", "progress", "log_every")


@dataclass
class RunResult:
    """What a run produced: the ``/snr`` attributes, timings and the results file's path."""

    path: Path
    snr: dict[str, Any]
    timing: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        return self.snr[key]


@dataclass
class Pipeline:
    """The instantiated, validated stages of one observer (no work done yet)."""

    observer: str
    background: Any
    signal: SignalSpec
    renderer: Any
    display: Any
    estimator: EstimatorSpec
    views: int
    image_shape: tuple[int, int]
    roi: tuple[int, int, int] | None
    p: int
    accumulated_views: int
    channels: Any = None
    internal_noise: Any = None

    @property
    def p_accumulated(self) -> int:
        """Length of the vectors the accumulators see (fewer when β = 0 views are identical)."""
        if self.accumulated_views == self.views:
            return self.p
        return self.p // self.views * self.accumulated_views


def build_pipeline(cfg: DictConfig) -> Pipeline:
    """Instantiate every stage and check the configuration; raises :class:`ConfigError`.

    Nothing expensive happens here, so mistakes surface before any image is generated.
    """
    _check_counts(cfg)
    background = _instantiate(cfg.background)
    signal = _instantiate(cfg.signal)
    renderer = _instantiate(cfg.render)
    display = _instantiate(cfg.display)
    estimator = _instantiate(cfg.estimator)

    full_views, height, width = renderer.output_shape(tuple(background.shape))
    roi = _roi(cfg.get("roi"), (full_views, height, width), renderer.method == "volume")
    views, *image_shape = roi if roi is not None else (full_views, height, width)
    image_shape = tuple(image_shape)
    p = views * image_shape[0] * image_shape[1]
    accumulated_views = 1 if _views_identical(renderer, display) else views
    channels = internal_noise = None
    if cfg.get("channels") is not None:
        spec = _instantiate(cfg.channels)
        if isinstance(spec, PlatisaSpec) and renderer.method != "volume":
            raise ConfigError(
                f"channels.design={spec.design} (Platiša et al.) reads the volume slice by "
                f"slice: it needs render=volume, got render.method={renderer.method}"
            )
        channels = spec.build(views, image_shape)
        p = channels.n_outputs(views)
        internal_noise = spec.internal_noise(p)
        if internal_noise is not None:
            accumulated_views = views  # independent noise per view: views no longer identical
    pipeline = Pipeline(
        observer=str(cfg.observer.name),
        background=background,
        signal=signal,
        renderer=renderer,
        display=display,
        estimator=estimator,
        views=views,
        image_shape=image_shape,
        roi=roi,
        p=p,
        accumulated_views=accumulated_views,
        channels=channels,
        internal_noise=internal_noise,
    )
    _check_estimator(cfg, pipeline)
    blocks = getattr(background, "streams", None)  # finite sources split into class blocks
    needed = sorted(_class_streams(cfg).values())
    if blocks is not None and needed[-1] >= blocks:
        raise ConfigError(
            f"class streams {needed} need background.streams >= {needed[-1] + 1} "
            f"(the file is split into {blocks} blocks)"
        )
    available = getattr(background, "n_per_stream", None)  # finite sources (user volumes)
    if available is not None and cfg.n_images > available:
        raise ConfigError(
            f"n_images={cfg.n_images} but the background holds {available} volumes per class; "
            f"set n_images <= {available}"
        )
    return pipeline


def _class_streams(cfg: DictConfig) -> dict[str, int]:
    """Random stream of each image class: 0 and 1, or ``cfg.class_streams`` (training runs)."""
    streams = cfg.get("class_streams")
    if streams is None:
        return dict(CLASS_STREAMS)
    values = list(streams)
    if (
        len(values) != 2
        or any(not isinstance(v, int) or isinstance(v, bool) or v < 0 for v in values)
        or values[0] == values[1]
    ):
        raise ConfigError(f"class_streams must be two different integers >= 0, got {streams!r}")
    return {"absent": values[0], "present": values[1]}


def _instantiate(node: DictConfig) -> Any:
    """``hydra.utils.instantiate`` with a constructor's ``ValueError`` surfaced as ConfigError."""
    from hydra.utils import instantiate

    try:
        return instantiate(node, _convert_="all")
    except ConfigError:
        raise
    except Exception as error:  # instantiate wraps constructor errors; surface the cause
        cause = error
        while cause.__cause__ is not None:
            cause = cause.__cause__
        raise ConfigError(f"invalid configuration: {cause}") from error


def _check_counts(cfg: DictConfig) -> None:
    for key, minimum in (("n_images", 2), ("batch_size", 1), ("checkpoint_every", 1)):
        value = cfg.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
            raise ConfigError(f"{key} must be an integer >= {minimum}, got {value!r}")
    if not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {cfg.seed!r}")
    _class_streams(cfg)
    for count in cfg.get("report_at") or ():
        if not isinstance(count, int) or not 2 <= count <= cfg.n_images:
            raise ConfigError(f"report_at entries must be integers in [2, n_images], got {count!r}")


def _roi(roi: Any, shape: tuple[int, int, int], volume: bool) -> tuple[int, int, int] | None:
    """Central region of interest as (views, rows, columns), or ``None`` for everything.

    ``roi: n`` keeps the central n × n pixels of every view, and for the ``volume`` method
    (Ideal3D, views = slices) the central n slices too: a central n³ sub-cube. ``[rows, cols]``
    or, for ``volume``, ``[slices, rows, cols]`` give each extent.
    """
    if roi is None:
        return None
    if isinstance(roi, int):
        values = (roi if volume else shape[0], roi, roi)
    else:
        values = tuple(int(r) for r in roi)
        if len(values) == 2:
            values = (shape[0], *values)
        elif len(values) != 3 or not volume:
            raise ConfigError(
                f"roi must be an int or [rows, cols] (or [slices, rows, cols] for "
                f"render.method=volume), got {roi!r}"
            )
    if not all(1 <= v <= s for v, s in zip(values, shape)):
        raise ConfigError(f"roi {roi!r} must lie within the rendered (views, rows, cols) {shape}")
    return values


def _views_identical(renderer: Any, display: Any) -> bool:
    """β = 0 stereo views are identical pixel by pixel (Section 2.1); so are the displayed ones
    when T treats the views alike. Their moments are then accumulated once (see ``_expand``)."""
    rig = getattr(renderer, "rig", None)
    if rig is None or renderer.method in ("slice", "volume") or rig.n_cameras < 2:
        return False
    if float(rig.beta) != 0.0:
        return False
    return _is_identity(display) or bool(getattr(display, "preserves_identical_views", False))


def _is_identity(display: Any) -> bool:
    from torchstereo.display import Identity

    return isinstance(display, Identity)


def _check_estimator(cfg: DictConfig, pipe: Pipeline) -> None:
    from torchstereo.stats import min_images

    name = pipe.estimator.name
    linear_display = bool(getattr(pipe.display, "is_linear", False))
    if name in ("theoretical", "known_difference"):
        if pipe.signal.space == "volume" and not pipe.renderer.is_linear:
            raise ConfigError(
                f"estimator {name} needs the signal difference Δ known, but render.method="
                f"{pipe.renderer.method} is not linear in the data; use estimator=unknown_means"
            )
        if not linear_display:
            raise ConfigError(
                f"estimator {name} needs a linear display operator T to know Δ; "
                "use estimator=unknown_means"
            )
    if name == "theoretical":
        if not pipe.renderer.is_linear:
            raise ConfigError(
                f"estimator theoretical pushes the background covariance through S (A K Aᵀ), "
                f"which needs a linear renderer; render.method={pipe.renderer.method} is not"
            )
        if not getattr(pipe.background, "has_analytic_covariance", False):
            raise ConfigError(
                f"background {type(pipe.background).__name__} has no analytic covariance; "
                "use estimator=known_difference or unknown_means"
            )
        if not (_white_selection(pipe) and pipe.p > COVARIANCE_MAX_P):
            _check_memory(cfg, pipe, matrices=3, p=pipe.p)
        if pipe.channels is not None and not _white_voxels(pipe):  # UᵀKU from the pixel K
            _check_memory(cfg, pipe, matrices=2, p=pipe.views * math.prod(pipe.image_shape))
        return
    blocks = cfg.get("paired_blocks") or 0
    if blocks and not (isinstance(blocks, int) and 2 <= blocks <= cfg.n_images // cfg.batch_size):
        raise ConfigError(
            f"paired_blocks must be 0 or an integer in [2, n_images / batch_size = "
            f"{cfg.n_images // cfg.batch_size}], got {blocks!r}"
        )
    matrices = len(pipe.estimator.classes) * (2 if blocks else 1)
    _check_memory(cfg, pipe, matrices=matrices, p=pipe.p_accumulated)
    needed = min_images(_min_images_key(pipe.estimator), pipe.p_accumulated)
    per_block = cfg.n_images // blocks if blocks else cfg.n_images
    have = per_block * len(pipe.estimator.classes)
    if have < needed:
        per_class = math.ceil(needed / len(pipe.estimator.classes))
        where = f"in each of the {blocks} paired blocks" if blocks else "in all"
        raise ConfigError(
            f"estimator {name} with p = {pipe.p_accumulated} needs at least {needed} images "
            f"{where} (n_images >= {per_class * max(blocks, 1)} per class); "
            f"got n_images={cfg.n_images}"
        )


def _min_images_key(estimator: EstimatorSpec) -> str:
    if estimator.name == "known_difference":
        return "known_difference_pooled" if estimator.pooled else "known_difference"
    return estimator.name


def _check_memory(cfg: DictConfig, pipe: Pipeline, *, matrices: int, p: int) -> None:
    budget = float(cfg.max_covariance_gb) * 1e9
    need = matrices * p * p * 8
    if need > budget:
        raise ConfigError(
            f"{pipe.observer}: p = {p} pixels means {matrices} float64 matrices of "
            f"{p * p * 8 / 1e9:.1f} GB ({need / 1e9:.1f} GB > max_covariance_gb="
            f"{cfg.max_covariance_gb}); set a region of interest (e.g. roi=8), use the analytic "
            "path (estimator=theoretical) where the background allows it, or raise "
            "max_covariance_gb if the machine has the memory"
        )


def _white_voxels(pipe: Pipeline) -> bool:
    """White noise seen through a selection renderer (slice, volume) and T = I: the pixel
    covariance is K = σ² I."""
    from torchstereo.volumes import WhiteNoise

    return (
        isinstance(pipe.background, WhiteNoise)
        and pipe.renderer.method in ("slice", "volume")
        and _is_identity(pipe.display)
    )


def _white_selection(pipe: Pipeline) -> bool:
    """:func:`_white_voxels` without channels: the data vector itself has K = σ² I."""
    return _white_voxels(pipe) and pipe.channels is None


def fingerprint(cfg: DictConfig) -> str:
    """Hash of everything that determines the numbers (not logging or resume switches)."""
    container = OmegaConf.to_container(cfg, resolve=True)
    for key in _NON_SEMANTIC_KEYS:
        container.pop(key, None)
    text = OmegaConf.to_yaml(OmegaConf.create(container), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run(cfg: DictConfig, *, output_dir: str | os.PathLike | None = None) -> RunResult | None:
    """Run the observer experiment described by ``cfg`` and write its run folder.

    ``output_dir`` (or ``cfg.output_dir``) is the run folder; the command line passes Hydra's.
    With ``cfg.sweep`` (lists of ``beta`` and ``amplitude``) every grid point gets a subfolder
    with its own ``results.h5``, computed in one pass over the images. Returns the rank-0
    :class:`RunResult` (a sweep's holds a dict of per-point SNR attributes); other ranks of a
    script-launched run get ``None``.
    """
    from hydra.utils import instantiate

    out = Path(output_dir or cfg.get("output_dir") or Path("outputs") / str(cfg.observer.name))
    cfg = _with_slice_templates(cfg, out)
    pipeline = build_pipeline(cfg)  # validate before anything else
    points = _points(cfg, out, base=pipeline)
    _check_sweep_memory(cfg, points)
    if not cfg.force:
        finished = [_finished(point) for point in points]
        if all(finished):
            log.info("%s already holds this finished run; set force=true to recompute", out)
            return finished[0] if len(points) == 1 else _sweep_result(out, finished)
    if not pipeline.estimator.classes:
        outputs = [_run_analytic(point.cfg, point.pipe, point.out) for point in points]
        return outputs[0] if len(points) == 1 else _sweep_result(out, outputs)
    fabric = instantiate(cfg.fabric)
    return fabric.launch(_worker, OmegaConf.to_container(cfg, resolve=True), str(out))


def _with_slice_templates(cfg: DictConfig, out: Path) -> DictConfig:
    """``cfg`` with the slice templates of a two-stage Platiša CHO (msCHO_a/b) fitted.

    Stage 1 is the 2D LG channels on every slice. Its moments come from a training run of
    ``channels.n_train`` images per class on the training streams (independent of the run's
    images; its folder is ``<out>/train``, so it resumes and is read back like any run), or
    from the analytic moments with ``estimator=theoretical``. The templates (Platiša's
    ``w_z = K_zz⁺Δ_z``, or the central slice's for every slice) go into the returned config.
    """
    node = cfg.get("channels")
    if node is None or node.get("_target_") != f"{PlatisaSpec.__module__}.PlatisaSpec":
        return cfg
    spec = _instantiate(node)
    if not spec.needs_training or spec.templates is not None:
        return cfg
    if cfg.get("sweep"):
        raise ConfigError(
            f"channels.design={spec.design} fits its templates for one configuration; run the "
            "points as a Hydra multirun (-m) instead of a sweep"
        )
    container = OmegaConf.to_container(cfg, resolve=True)
    train = OmegaConf.create(container)
    train.channels = spec.stage1()
    train.n_images = int(spec.n_train)
    train.class_streams = list(TRAINING_STREAMS)
    train.paired_blocks = 0
    train.report_at = None
    if train.estimator.name != "theoretical":
        train.estimator.name = "unknown_means"
    try:
        pipe = build_pipeline(train)
    except ConfigError as error:
        raise ConfigError(f"training the {spec.design} slice templates: {error}") from error
    if pipe.estimator.name == "theoretical":
        delta, covariance = _known_delta(pipe), analytic_covariance(pipe)
    else:
        log.info("fitting the %s slice templates on %d images per class", spec.design,
                 spec.n_train)  # fmt: skip
        result = run(train, output_dir=out / "train")
        stored = read_results(result.path)
        delta = torch.as_tensor(stored["mean_present"] - stored["mean_absent"])
        covariance = torch.as_tensor(stored["covariance"])
    cho = spec.observer(pipe.views, pipe.image_shape)
    templates = cho.templates(delta, covariance, rtol=pipe.estimator.rtol)
    fitted = OmegaConf.create(container)
    fitted.channels.templates = templates.tolist()
    return fitted


def _finished(point: _Point) -> RunResult | None:
    """The stored result of a finished point, ``None`` if there is none; refuses a folder that
    holds the result of another configuration."""
    path = point.out / "results.h5"
    if not is_complete(path):
        return None
    stored = read_results(path, datasets=False)
    if stored["attrs"].get("fingerprint") != fingerprint(point.cfg):
        raise ConfigError(
            f"{point.out} holds a finished run of another configuration; choose another run "
            "folder (hydra.run.dir=...) or set force=true to overwrite it"
        )
    return RunResult(path=path, snr=stored["snr"], timing=stored["timing"])


def _check_sweep_memory(cfg: DictConfig, points: list[_Point]) -> None:
    """All accumulators of a sweep together must fit ``max_covariance_gb``."""
    if len(points) == 1 or not points[0].pipe.estimator.classes:
        return
    sizes = {point.absent_key: point.pipe.p_accumulated for point in points}
    if "present" in points[0].pipe.estimator.classes:
        sizes.update({point.present_key: point.pipe.p_accumulated for point in points})
    need = sum(8 * p * p for p in sizes.values()) * (2 if cfg.get("paired_blocks") else 1)
    if need > float(cfg.max_covariance_gb) * 1e9:
        raise ConfigError(
            f"the sweep's {len(sizes)} covariance accumulators need {need / 1e9:.1f} GB > "
            f"max_covariance_gb={cfg.max_covariance_gb}; sweep fewer points per run or raise "
            "max_covariance_gb"
        )


# ---------------------------------------------------------------------------------------------
# Analytic observers (Ideal2D_T): K and Δ known, nothing sampled.


def _known_delta(pipe: Pipeline, device: torch.device | str = "cpu") -> torch.Tensor:
    """Δ = T S s for a known signal (linear S and T), as a float64 vector of length p."""
    n_views, height, width = pipe.renderer.output_shape(tuple(pipe.background.shape))
    if pipe.signal.space == "volume":
        views = pipe.renderer(pipe.signal.volume(device=device)[None])
    else:
        image = pipe.signal.image((height, width), device=device)
        views = image.expand(1, n_views, height, width).contiguous()
    views = _crop(pipe.display(views), pipe.roi)
    if pipe.channels is not None:
        return pipe.channels.to(views.device)(views).reshape(-1).double().cpu()
    return views.reshape(-1).double().cpu()


def _vectors(pipe: Pipeline, views: torch.Tensor, indices, seed: int, stream: int) -> torch.Tensor:
    """The observer's data vectors ``(B, p_accumulated)``: pixels of the accumulated views, or
    their channel outputs (plus internal noise) for a channelized observer."""
    views = views[:, : pipe.accumulated_views]
    if pipe.channels is None:
        return views.reshape(len(views), -1)
    outputs = pipe.channels(views)
    if pipe.internal_noise is not None:
        outputs = pipe.internal_noise(outputs, indices=indices, seed=seed, stream=stream)
    return outputs


def _crop(views: torch.Tensor, roi: tuple[int, int, int] | None) -> torch.Tensor:
    """The central ``roi`` of ``(..., views, H, W)``."""
    if roi is None:
        return views
    slices = []
    for extent, size in zip(roi, views.shape[-3:]):
        start = (size - extent) // 2
        slices.append(slice(start, start + extent))
    return views[(..., *slices)]


def analytic_covariance(pipe: Pipeline) -> torch.Tensor:
    """K_L = T A K_b Aᵀ Tᵀ (float64, p × p) from the renderer's and display's matrices.

    Only the voxels that some pixel reads enter K_b, so a slice renderer needs a 1024-voxel
    covariance, not the 32,768-voxel one. With channels U the result is UᵀK_LU; for white noise
    through a selection renderer (K_L = σ²I) that is σ²UᵀU, never forming K_L.
    """
    if pipe.channels is not None and _white_voxels(pipe):
        channels = pipe.channels.matrix((pipe.views, *pipe.image_shape)).double()
        covariance = float(pipe.background.std) ** 2 * (channels.T @ channels)
        if pipe.internal_noise is not None:
            covariance = covariance + torch.diag(pipe.internal_noise.std.double() ** 2)
        return covariance
    volume_shape = tuple(pipe.background.shape)
    matrix = pipe.renderer.matrix().coalesce()
    views, height, width = pipe.renderer.output_shape(volume_shape)
    rows = _roi_pixel_rows(views, (height, width), pipe.roi)
    dense_rows = torch.index_select(matrix, 0, rows).coalesce()
    voxel_ids, local_cols = torch.unique(dense_rows.indices()[1], return_inverse=True)
    a_sub = torch.zeros(rows.numel(), voxel_ids.numel(), dtype=torch.float64)
    a_sub.index_put_(
        (dense_rows.indices()[0], local_cols), dense_rows.values().double(), accumulate=True
    )
    k_voxels = pipe.background.covariance(voxel_ids)
    covariance = a_sub @ k_voxels @ a_sub.T
    display_matrix = _display_matrix(pipe)
    if display_matrix is not None:
        covariance = display_matrix @ covariance @ display_matrix.T
    if pipe.channels is not None:
        channels = pipe.channels.matrix((pipe.views, *pipe.image_shape)).to_dense().double()
        covariance = channels.T @ covariance @ channels
        if pipe.internal_noise is not None:
            covariance = covariance + torch.diag(pipe.internal_noise.std.double() ** 2)
    return covariance


def _display_matrix(pipe: Pipeline) -> torch.Tensor | None:
    if _is_identity(pipe.display):
        return None
    dense = pipe.display.matrix((pipe.views, *pipe.image_shape)).to_dense().double()
    return dense


def _roi_pixel_rows(
    views: int, shape: tuple[int, int], roi: tuple[int, int, int] | None
) -> torch.Tensor:
    index = torch.arange(views * shape[0] * shape[1]).reshape(views, *shape)
    return _crop(index, roi).reshape(-1)


def _run_analytic(cfg: DictConfig, pipe: Pipeline, out: Path) -> RunResult:
    from torchstereo.stats import kprime_stereo, snr_theoretical

    start = time.perf_counter()
    delta = _known_delta(pipe)
    if _white_selection(pipe) and pipe.p > COVARIANCE_MAX_P:
        # K = σ² I: SNR² = ΔᵀΔ/σ² without forming a p × p matrix (Ideal3D at full size).
        variance = float(pipe.background.std) ** 2
        reduced = snr_theoretical(delta.norm().reshape(1), torch.full((1, 1), variance))
        result = dataclasses.replace(
            reduced, rank=pipe.p, p=pipe.p, delta=delta, template=delta / variance
        )
        covariance = None
    else:
        covariance = analytic_covariance(pipe)
        result = snr_theoretical(delta, covariance, rtol=pipe.estimator.rtol)
    seconds = time.perf_counter() - start
    kprime = None
    if covariance is not None and pipe.channels is None:
        kprime = kprime_stereo(covariance, pipe.image_shape[1], pipe.image_shape[0], pipe.views)
    datasets = {
        "signal": delta,
        "template": result.template,
        "covariance": covariance,
        "kprime": kprime,
    }
    timing = {"estimate_s": seconds, "total_s": seconds}
    path = _write(cfg, pipe, out, result, datasets=datasets, timing=timing)
    _log_result(pipe, result, seconds, images=0)
    with RunLogger(out / "tensorboard", enabled=bool(cfg.tensorboard)) as logger:
        logger.snr(result, 0)
        _log_tensorboard(logger, cfg, pipe, result, datasets)
    return RunResult(path=path, snr=_snr_attrs(result), timing=timing)


# ---------------------------------------------------------------------------------------------
# Sampled observers: the streaming loop, one per rank.


class _Schedule:
    """Which image indices each rank handles at each step.

    Batch ``b`` holds indices ``[b·batch, (b + 1)·batch)`` of every class; at step ``s`` rank
    ``r`` of ``R`` handles batch ``s·R + r``. All ranks take the same number of steps, so the
    collective merges at evaluation points line up.
    """

    def __init__(self, n_images: int, batch_size: int, world_size: int) -> None:
        self.n_images, self.batch_size, self.world_size = n_images, batch_size, world_size
        self.n_batches = math.ceil(n_images / batch_size)
        self.n_steps = math.ceil(self.n_batches / world_size)

    def indices(self, step: int, rank: int) -> torch.Tensor | None:
        batch = step * self.world_size + rank
        if batch >= self.n_batches:
            return None
        start = batch * self.batch_size
        return torch.arange(start, min(start + self.batch_size, self.n_images))

    def images_after(self, step: int) -> int:
        """Images per class accumulated over all ranks once ``step`` is done."""
        return min(self.n_images, (step + 1) * self.world_size * self.batch_size)


def _block_end_steps(schedule: _Schedule, n_blocks: int) -> set[int]:
    """Steps after which each of ``n_blocks`` consecutive blocks of images ends."""
    if not n_blocks:
        return set()
    ends = set()
    for block in range(1, n_blocks + 1):
        count = math.ceil(block * schedule.n_images / n_blocks)
        ends.add(next(s for s in range(schedule.n_steps) if schedule.images_after(s) >= count))
    return ends


def _evaluation_steps(cfg: DictConfig, schedule: _Schedule) -> dict[int, str]:
    """Steps after which the running estimate is computed: "log" (TensorBoard only) or
    "report" (also kept in ``/convergence``). The final estimate follows the last step."""
    steps: dict[int, str] = {}
    marks = [(int(n), "report") for n in cfg.get("report_at") or ()]
    if cfg.get("log_every"):
        every = int(cfg.log_every)
        marks += [(n, "log") for n in range(every, cfg.n_images, every)]
    for count, kind in sorted(marks):
        step = next(s for s in range(schedule.n_steps) if schedule.images_after(s) >= count)
        if step < schedule.n_steps - 1 and steps.get(step) != "report":
            steps[step] = kind
    return steps


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run a block with ``n`` intra-op CPU threads, restoring the setting afterwards.

    The plan renderer's gathers are memory-bound: on 2 cores one thread rendered MIP at 47.6k
    views/s against 43.7k with two, and with another process busy on one core the two-thread
    gather collapsed to under 1k views/s (OpenMP barriers waiting on a descheduled thread)
    while one thread kept 43k. So rendering runs single-threaded on CPU.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class _DeferredInterrupt:
    """Turn Ctrl-C into a flag checked between steps, so the checkpoint written on interrupt
    holds whole steps only (a step updates both classes' moments)."""

    def __init__(self) -> None:
        import signal
        import threading

        self.requested = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:  # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


@dataclass
class _Point:
    """One grid point of a run: its own config and pipeline, and its results folder."""

    name: str
    cfg: DictConfig
    pipe: Pipeline
    out: Path

    @property
    def beta(self) -> float:
        return float(self.cfg.render.get("beta", 0.0))

    @property
    def absent_key(self) -> str:
        return f"absent/beta={self.beta:g}"

    @property
    def present_key(self) -> str:
        return f"present/{self.name or 'run'}"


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


def _points(cfg: DictConfig, out: Path, base: Pipeline | None = None) -> list[_Point]:
    """The run's grid points; ``base`` is ``cfg``'s pipeline if already built (single runs)."""
    return [
        _Point(
            name,
            point,
            base if base and not name else build_pipeline(point),
            out / name if name else out,
        )  # fmt: skip
        for name, point in sweep_configs(cfg)
    ]


def _worker(fabric: Any, container: dict, out_dir: str) -> RunResult | None:
    """One rank's streaming loop over every grid point of the run.

    Each batch of image indices is generated once per class and shared by every point: the
    signal-absent images by all amplitudes, the background realisations of the signal-present
    class by all amplitudes and angles. A point's moments are therefore exactly those of the
    equivalent single run (volume i depends only on seed, class and i), and differences between
    points are paired.
    """
    from torchstereo.stats import CovarianceAccumulator

    cfg = OmegaConf.create(container)
    out = Path(out_dir)
    points = _points(cfg, out)
    first = points[0].pipe
    rank, world = fabric.global_rank, fabric.world_size
    device = fabric.device
    background = first.background
    display = first.display.to(device) if hasattr(first.display, "to") else first.display
    renderers = {}
    for point in points:
        renderers.setdefault(point.absent_key, point.pipe.renderer.to(device))
    classes = first.estimator.classes
    schedule = _Schedule(cfg.n_images, cfg.batch_size, world)
    budget = int(cfg.max_covariance_gb * 1e9)
    accumulators: dict[str, Any] = {}
    for point in points:
        size = point.pipe.p_accumulated
        accumulators.setdefault(point.absent_key, CovarianceAccumulator(size, max_bytes=budget))
        if "present" in classes:
            accumulators[point.present_key] = CovarianceAccumulator(size, max_bytes=budget)
    key = fingerprint(cfg) + f"-world{world}"
    ckpt = checkpoint_path(out, rank)
    start_step = 0
    timing = {
        "generate_s": 0.0,
        "render_s": 0.0,
        "display_s": 0.0,
        "accumulate_s": 0.0,
        "total_s": 0.0,
    }
    samples: dict[str, torch.Tensor] = {}
    history: dict[str, list[float]] = {"n_images": [], "snr": [], "ci_low": [], "ci_high": []}
    state = load_checkpoint(ckpt, fingerprint=key) if cfg.resume and not cfg.force else None
    if state is not None:
        for name, acc in accumulators.items():
            acc.load_state_dict(state["accumulators"][name])
        start_step = state["next_step"]
        timing.update(state["timing"])
        samples.update(state["samples"])
        history = state["history"]
        if rank == 0:
            log.info("resuming %s from step %d of %d", out, start_step, schedule.n_steps)

    # Paired blocks (batch means): the images are cut into ``paired_blocks`` consecutive blocks
    # of indices; each block's moments are estimated on their own (for every point, from the
    # same images) and then merged into the totals, so the totals are unchanged.
    n_blocks = int(cfg.get("paired_blocks") or 0)
    block_ends = _block_end_steps(schedule, n_blocks)
    current = accumulators
    block_record = {
        point.name: {"n_images": [], "snr": [], "snr2_unbiased": []} for point in points
    }
    if n_blocks:
        current = {name: CovarianceAccumulator(acc.p, max_bytes=budget)
                   for name, acc in accumulators.items()}  # fmt: skip
        if state is not None:
            for name, acc in current.items():
                acc.load_state_dict(state["block_accumulators"][name])
            block_record = state["block_record"]

    def close_block(step: int) -> None:
        nonlocal current
        merged_block = {name: acc.sync(fabric) for name, acc in current.items()}
        if rank == 0:
            for point in points:
                estimate = _estimate(point.pipe, *moments_of(point, merged_block), final=False)
                record_ = block_record[point.name]
                record_["n_images"].append(merged_block[point.absent_key].n)
                record_["snr"].append(math.nan if estimate is None else estimate.snr)
                record_["snr2_unbiased"].append(
                    math.nan if estimate is None else estimate.snr2_unbiased
                )
        for name, acc in current.items():
            accumulators[name].merge(acc)
        current = {name: CovarianceAccumulator(acc.p, max_bytes=budget)
                   for name, acc in accumulators.items()}  # fmt: skip

    signals = {}
    for point in points:
        signal = point.pipe.signal
        if signal.space == "volume":
            signals[point.present_key] = ("volume", signal.volume(device=device))
        else:
            height, width = point.pipe.renderer.output_shape(tuple(background.shape))[1:]
            signals[point.present_key] = ("image", signal.image((height, width), device=device))
    single = len(points) == 1
    evaluations = _evaluation_steps(cfg, schedule) if single and not n_blocks else {}

    def tick(name: str, since: float) -> float:
        now = time.perf_counter()
        timing[name] += now - since
        return now

    def accumulate(acc_key: str, point: _Point, views: torch.Tensor, indices, stream) -> None:
        t0 = time.perf_counter()
        views = _crop(display(views, indices=indices, seed=cfg.seed, stream=stream), point.pipe.roi)
        t0 = tick("display_s", t0)
        if indices[0] == 0 and acc_key not in samples:
            samples[acc_key] = views[: cfg.samples_to_save].detach().cpu()
        current[acc_key].update(_vectors(point.pipe, views, indices, cfg.seed, stream))
        tick("accumulate_s", t0)

    # One volume buffer reused by every batch: fresh 32 MiB allocations cost page faults.
    reuse = "out" in inspect.signature(background.sample).parameters
    buffer = torch.empty((cfg.batch_size, *background.shape), device=device) if reuse else None

    streams = _class_streams(cfg)

    def sample(indices: torch.Tensor, name: str) -> torch.Tensor:
        kwargs = {"out": buffer[: len(indices)]} if reuse else {}
        stream = streams[name]
        return background.sample(indices, cfg.seed, stream=stream, device=device, **kwargs)

    def render(key: str, volumes: torch.Tensor) -> torch.Tensor:
        if volumes.device.type != "cpu":
            return renderers[key](volumes)
        with _torch_threads(1):
            return renderers[key](volumes)

    def process(indices: torch.Tensor) -> None:
        t0 = time.perf_counter()
        volumes = sample(indices, "absent")
        t0 = tick("generate_s", t0)
        done = set()
        for point in points:
            if point.absent_key not in done:
                done.add(point.absent_key)
                views = render(point.absent_key, volumes)
                t0 = tick("render_s", t0)
                accumulate(point.absent_key, point, views, indices, streams["absent"])
                t0 = time.perf_counter()
        if "present" not in classes:
            return
        volumes = sample(indices, "present")
        t0 = tick("generate_s", t0)
        for point in points:
            space, signal = signals[point.present_key]
            scene = volumes + signal if space == "volume" else volumes
            views = render(point.absent_key, scene)
            if space == "image":
                views = views + signal
            t0 = tick("render_s", t0)
            accumulate(point.present_key, point, views, indices, streams["present"])
            t0 = time.perf_counter()

    def save(next_step: int) -> None:
        timing["total_s"] = wall_offset + time.perf_counter() - wall_start
        state = {
            "next_step": next_step,
            "accumulators": {name: acc.state_dict() for name, acc in accumulators.items()},
            "timing": dict(timing),
            "history": history,
            "samples": samples,
            "block_accumulators": {name: acc.state_dict() for name, acc in current.items()}
            if n_blocks
            else None,
            "block_record": block_record,
        }
        save_checkpoint(ckpt, state, fingerprint=key)

    def moments_of(point: _Point, merged: dict) -> tuple[Any, Any]:
        return merged[point.absent_key], merged.get(point.present_key)

    progress = None
    if rank == 0 and cfg.get("progress", True):
        from tqdm.auto import tqdm

        progress = tqdm(
            total=schedule.n_images,
            initial=schedule.images_after(start_step - 1) if start_step else 0,
            unit="img",
            desc=first.observer if single else f"{first.observer} × {len(points)}",
        )
    logger = RunLogger(out / "tensorboard", enabled=rank == 0 and single and bool(cfg.tensorboard))
    wall_start = time.perf_counter()
    wall_offset = timing["total_s"]  # time spent before a resume
    interrupt = _DeferredInterrupt()

    def record(estimate, n_now: int, *, keep: bool) -> None:
        logger.snr(estimate, n_now)
        elapsed = wall_offset + time.perf_counter() - wall_start
        logger.scalars({"throughput/images_per_s": _rate(first, n_now, elapsed)}, n_now)
        if keep:
            for name, value in (
                ("n_images", n_now),
                ("snr", estimate.snr),
                ("ci_low", estimate.ci_low),
                ("ci_high", estimate.ci_high),
            ):
                history[name].append(float(value))

    try:
        for step in range(start_step, schedule.n_steps):
            indices = schedule.indices(step, rank)
            if indices is not None:
                process(indices)
            if progress is not None:
                progress.update(schedule.images_after(step) - progress.n)
            if step in block_ends:
                close_block(step)
            kind = evaluations.get(step)
            if kind is not None:
                merged = {name: acc.sync(fabric) for name, acc in accumulators.items()}
                if rank == 0:
                    running = _estimate(first, *moments_of(points[0], merged), final=False)
                    if running is not None:
                        record(running, schedule.images_after(step), keep=kind == "report")
            if (step + 1) % cfg.checkpoint_every == 0 and step + 1 < schedule.n_steps:
                save(step + 1)
            if interrupt.requested:
                save(step + 1)
                if rank == 0:
                    log.warning(
                        "interrupted: checkpoint saved after step %d in %s", step, ckpt.parent
                    )
                raise KeyboardInterrupt
    finally:
        interrupt.restore()
        if progress is not None:
            progress.close()
    merged = {name: acc.sync(fabric) for name, acc in accumulators.items()}
    save(schedule.n_steps)
    if rank != 0:
        logger.close()
        return None
    loop_seconds = timing["total_s"]
    images = cfg.n_images * len(classes)
    outputs = []
    with logger:
        for point in points:
            pipe = point.pipe
            t0 = time.perf_counter()
            absent, present = moments_of(point, merged)
            result = _estimate(pipe, absent, present, final=True)
            point_timing = dict(timing, estimate_s=time.perf_counter() - t0)
            point_timing["images_per_s"] = images * len(points) / max(loop_seconds, 1e-12)
            if single:
                record(result, cfg.n_images, keep=bool(cfg.get("report_at")))
            result = _expand_identical_views(pipe, result)
            point_samples = {
                "absent": samples.get(point.absent_key),
                "present": samples.get(point.present_key),
            }
            datasets = _datasets(pipe, absent, present, result, point_samples)
            groups = {"convergence": history} if single and history["n_images"] else {}
            if n_blocks:
                groups["blocks"] = block_record[point.name]
            path = _write(
                point.cfg,
                pipe,
                point.out,
                result,
                datasets=datasets,
                timing=point_timing,
                groups=groups,
            )
            if single:
                _log_tensorboard(logger, point.cfg, pipe, result, datasets)
            else:
                with RunLogger(point.out / "tensorboard", enabled=bool(cfg.tensorboard)) as own:
                    own.snr(result, cfg.n_images)
                    _log_tensorboard(own, point.cfg, pipe, result, datasets)
            _log_result(pipe, result, loop_seconds, images=images * len(points))
            outputs.append(RunResult(path=path, snr=_snr_attrs(result), timing=point_timing))
    return outputs[0] if single else _sweep_result(out, outputs)


def _log_tensorboard(logger: RunLogger, cfg: DictConfig, pipe: Pipeline, result, datasets) -> None:
    for name in ("absent", "present"):
        views = datasets.get(f"samples/{name}")
        if views is not None:
            logger.views(f"samples/{name}", views[0])
    if pipe.channels is None:
        logger.heatmap("signal/delta", result.delta.reshape(-1, pipe.image_shape[1]).float())
    if datasets.get("kprime") is not None:
        logger.heatmap("covariance/kprime", datasets["kprime"])
    metrics = {
        "hparam/snr": result.snr,
        "hparam/ci_low": result.ci_low,
        "hparam/ci_high": result.ci_high,
    }
    logger.hparams(_hparams(cfg), metrics)


def _sweep_result(out: Path, outputs: list[RunResult]) -> RunResult:
    """A sweep's summary: per-point SNRs keyed by point folder, the folder as its path."""
    snr = {result.path.parent.name: result.snr for result in outputs}
    return RunResult(path=out, snr=snr, timing=outputs[0].timing)


def _rate(pipe: Pipeline, images_per_class: int, seconds: float) -> float:
    """Images (all classes) per second."""
    return images_per_class * len(pipe.estimator.classes) / seconds


def _estimate(pipe: Pipeline, absent, present, *, final: bool):
    """The estimator on merged moments; ``None`` while too few images (not at the end)."""
    from torchstereo.stats import snr_known_difference, snr_unknown_means

    spec = pipe.estimator
    try:
        if spec.name == "unknown_means":
            return snr_unknown_means(absent, present, level=spec.level, rtol=spec.rtol)
        delta = _known_delta(pipe)[: pipe.p_accumulated]
        pooled = present if spec.pooled else None
        return snr_known_difference(delta, absent, pooled, level=spec.level, rtol=spec.rtol)
    except ValueError:
        if final:
            raise
        return None


def _expand_identical_views(pipe: Pipeline, result):
    """Report a result computed on one of V identical views for the full stereo vector.

    With L = [x, x, …] the covariance is J ⊗ K (J all-ones V × V), whose non-zero eigenvalues are
    V·λ(K) with the same eigenvectors tiled, so T = ΔᵀK_L⁺Δ, the rank r and every estimator and
    interval (which depend on r, not p) are unchanged; only p, Δ and the template K_L⁺Δ = w/V
    (tiled) are restated for the full vector.
    """
    if pipe.accumulated_views == pipe.views:
        return result
    tile = pipe.views
    return dataclasses.replace(
        result,
        p=pipe.p,
        delta=result.delta.repeat(tile),
        template=result.template.repeat(tile) / tile,
    )


def _datasets(pipe: Pipeline, absent, present, result, samples: dict) -> dict[str, Any]:
    """The arrays of ``results.h5`` for one point, restated for the full vector (all views)."""
    from torchstereo.stats import kprime_stereo

    tile = pipe.views // pipe.accumulated_views
    out: dict[str, Any] = {"signal": result.delta, "template": result.template}
    out["mean_absent"] = absent.mean.repeat(tile)
    if present is not None:
        out["mean_present"] = present.mean.repeat(tile)
    if present is not None and pipe.estimator.name == "unknown_means":
        covariance = (absent.scatter + present.scatter) / (absent.n + present.n - 2)
    else:
        covariance = absent.covariance
    if tile > 1:
        covariance = covariance.repeat(tile, tile)
    out["covariance"] = covariance if covariance.shape[0] <= COVARIANCE_MAX_P else None
    if pipe.channels is None:  # K′ is a map of pixel offsets; channel outputs have none
        out["kprime"] = kprime_stereo(
            covariance, pipe.image_shape[1], pipe.image_shape[0], pipe.views
        )
    for name, views in samples.items():
        if views is not None:
            out[f"samples/{name}"] = views
    return out


def _write(cfg, pipe, out: Path, result, *, datasets, timing, groups=None) -> Path:
    root = {
        "config": OmegaConf.to_yaml(cfg, resolve=True),
        "torchstereo_version": torchstereo.__version__,
        "observer": pipe.observer,
        "seed": int(cfg.seed),
        "fingerprint": fingerprint(cfg),
    }
    return write_results(
        out / "results.h5",
        root_attrs=root,
        snr=_snr_attrs(result),
        datasets=datasets,
        timing=timing,
        groups=groups,
    )


def _snr_attrs(result) -> dict[str, Any]:
    """The ``/snr`` attributes; ``gamma`` is stored as NaN where the estimator defines none."""
    return {"gamma": None, **result.attrs()}


def _hparams(cfg: DictConfig) -> dict[str, Any]:
    return {
        "observer": cfg.observer.name,
        "background": cfg.background._target_.rsplit(".", 1)[-1],
        "beta": cfg.render.get("beta", 0.0),
        "method": cfg.render.get("method"),
        "amplitude": cfg.signal.get("amplitude"),
        "n_images": cfg.n_images,
        "seed": cfg.seed,
    }


def _log_result(pipe: Pipeline, result, seconds: float, *, images: int) -> None:
    rate = f", {images / seconds:,.0f} images/s" if images else ""
    log.info(
        "%s: SNR = %.4f, %g%% interval [%.4f, %.4f], rank %d of p = %d, %s estimator, %.1f s%s",
        pipe.observer,
        result.snr,
        100 * result.level,
        result.ci_low,
        result.ci_high,
        result.rank,
        result.p,
        result.estimator,
        seconds,
        rate,
    )

"""Checks that run before any image is generated: each failure is one ConfigError line."""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

from omegaconf import DictConfig

from torchstereo.config import ConfigError, EstimatorSpec, check_stereo_angle
from torchstereo.settings import RunSettings

if TYPE_CHECKING:  # check_counts runs before torch is loaded: a refused value answers at once
    from torchstereo.observer import Observer


def check_counts(cfg: DictConfig) -> RunSettings:
    """The run's settings (image counts, batch size, checkpoint interval, seed, report points,
    switches, budgets, blocks: :class:`~torchstereo.settings.RunSettings` checks each field as
    it is made), the geometry and the running points; returns the settings."""
    settings = RunSettings.from_config(cfg)
    check_geometry(cfg, settings)
    check_running_points(settings)
    return settings


#: Image indices are int64 (torchstereo.random): ``n_images`` stays below this.
MAX_IMAGES = 2**63 - 1
#: Most running-SNR points (``log_every``) of one run: each is a whole estimate.
MAX_RUNNING_POINTS = 10_000


def check_running_points(settings: RunSettings) -> None:
    """``n_images`` within the index range, and ``log_every`` leaving at most
    :data:`MAX_RUNNING_POINTS` running estimates (``n_images=10**12`` with the default
    ``log_every`` would list 10⁸ of them before the first image)."""
    n = settings.n_images
    if n > MAX_IMAGES:
        raise ConfigError(f"n_images must be below 2**63 (image indices are int64), got {n}")
    every = settings.log_every
    if every and n // every > MAX_RUNNING_POINTS:
        raise ConfigError(
            f"log_every={every} asks for {n // every:,} running estimates over n_images={n:,} "
            f"(at most {MAX_RUNNING_POINTS:,}); set log_every >= "
            f"{math.ceil(n / MAX_RUNNING_POINTS)}, or log_every=0 for none"
        )


def check_geometry(cfg: DictConfig, settings: RunSettings) -> None:
    """``size`` (an edge, or [D, H, W]) and ``roi`` (null, an edge, or a list of them) are
    positive integers, one volume fits the memory budget, and ``render.beta`` is a stereo
    angle, before any stage is built (``size: null``: given images or volumes, whose shape is
    their own)."""
    size = cfg.get("size")
    if size is not None:
        _check_size(settings, size)
    render = cfg.get("render")
    if render is not None and render.get("beta") is not None:
        check_stereo_angle(render.get("beta"))
    roi = cfg.get("roi")
    if roi is None:
        return
    parts = list(roi) if isinstance(roi, list | tuple) or hasattr(roi, "__len__") else [roi]
    if not 1 <= len(parts) <= 3 or not all(_positive_int(part) for part in parts):
        raise ConfigError(
            f"roi must be null, a positive integer, or [rows, cols] / [slices, rows, cols] of "
            f"them, got {roi!r}"
        )


def _check_size(settings: RunSettings, size) -> None:
    edges = list(size) if isinstance(size, list | tuple) or hasattr(size, "__len__") else [size]
    if len(edges) not in (1, 3) or not all(_positive_int(e) for e in edges):
        raise ConfigError(f"size must be a positive integer or [D, H, W] of them, got {size!r}")
    voxels = math.prod(edges) ** (3 if len(edges) == 1 else 1)
    limit = settings.max_memory_gb
    budget = float(limit) * 1e9 if limit is not None else _default_budget()
    if 4 * voxels > budget:
        raise ConfigError(
            f"size={size}: one float32 volume needs {4 * voxels / 1e9:.3g} GB, more than the "
            f"memory budget of {budget / 1e9:.3g} GB (max_memory_gb); choose a smaller size"
        )
    batch = settings.batch_size
    if _positive_int(batch) and 2 * 4 * batch * voxels > budget:
        # the volume batch of torchstereo.engine.memory.memory_items, weighed from the numbers
        # before any stage is built (a signal volume of size=700 alone takes seconds)
        need = 2 * 4 * batch * voxels
        where = "max_memory_gb" if limit is not None else "80% of this machine's memory"
        raise ConfigError(
            f"size={size}, batch_size={batch}: the run needs at least {need / 1e9:.1f} GB "
            f"(volume batch (buffer and volumes + signal) {need / 1e9:.1f} GB), more than "
            f"{budget / 1e9:.1f} GB ({where}); lower batch_size or size, or raise "
            "max_memory_gb if the machine has the memory"
        )


def _positive_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _default_budget() -> float:
    """:func:`torchstereo.engine.memory.default_budget` (80% of the physical memory, or ∞),
    by the same rule, without loading the engine's torch modules."""
    try:
        return 0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return math.inf


def check_point(settings: RunSettings, observer: Observer, estimator: EstimatorSpec) -> None:
    """The estimator fits the observer, the memory budget holds and the source is big enough
    (for the run's ``settings``: its images per class, paired blocks and budgets)."""
    if estimator.name in ("theoretical", "known_difference") and not observer.knows_delta:
        raise ConfigError(
            f"estimator {estimator.name} needs the signal difference Δ known, but Δ passes "
            f"through a non-linear stage (render.method={observer.renderer.method}, display "
            f"{type(observer.display).__name__}); use estimator=unknown_means"
        )
    signal = observer.signal
    if estimator.name == "unknown_means" and signal.known and not signal.added:
        raise ConfigError(
            "images.signal gives the known Δ of the given images, which estimator=unknown_means "
            "would ignore: add estimator=known_difference, or leave images.signal=null"
        )
    if estimator.name == "theoretical":
        _check_analytic(settings, observer)
    else:
        _check_sampled(settings, observer, estimator)
        _check_interval(observer, estimator)
    _check_source(settings, observer)


def _check_interval(observer: Observer, estimator: EstimatorSpec) -> None:
    """The influence interval needs the decision variables of a sample of images."""
    needs = estimator.interval == "influence" or (
        estimator.interval == "auto" and not observer.gaussian_data
    )
    if needs and estimator.interval_sample == 0:
        raise ConfigError(
            "estimator.interval_sample=0 keeps no images, but these images are not known to be "
            "Gaussian and their interval (estimator.interval=influence) is measured on a sample "
            "of them: set estimator.interval_sample >= 100, or estimator.interval=exact to "
            "report the Gaussian interval"
        )


def _check_analytic(settings: RunSettings, observer: Observer) -> None:
    from torchstereo.io.results import COVARIANCE_MAX_P

    if not observer.renderer.is_linear:
        raise ConfigError(
            "estimator theoretical pushes the background covariance through S (A K Aᵀ), which "
            f"needs a linear renderer; render.method={observer.renderer.method} is not"
        )
    if not observer.background.has_analytic_covariance:
        raise ConfigError(
            f"background {type(observer.background).__name__} has no analytic covariance; "
            "use estimator=known_difference or unknown_means"
        )
    if not (observer.white_data_variance is not None and observer.p > COVARIANCE_MAX_P):
        check_memory(settings, observer, matrices=3, p=observer.p)
    if observer.channels is not None and observer.white_voxel_variance is None:
        pixels = observer.views * math.prod(observer.image_shape)
        check_memory(settings, observer, matrices=2, p=pixels)  # UᵀKU from the pixel K


def _check_sampled(settings: RunSettings, observer: Observer, estimator: EstimatorSpec) -> None:
    blocks = settings.paired_blocks
    p = observer.p_accumulated
    check_memory(settings, observer, matrices=len(estimator.classes) * (2 if blocks else 1), p=p)
    # the structural rank of the sampled covariance is known only after sampling; p bounds it,
    # and the estimator itself refuses when the structural rank leaves too few images
    needed = estimator.build().min_images(p)
    per_block = settings.n_images // blocks if blocks else settings.n_images
    if per_block * len(estimator.classes) < needed:
        per_class = math.ceil(needed / len(estimator.classes))
        where = f"in each of the {blocks} paired blocks" if blocks else "in all"
        if _given_images(observer):  # the user gave the images: no n_images was ever set
            raise ConfigError(
                f"estimator {estimator.name} with p = {p} values per image (the bound of the "
                f"structural rank) needs at least {needed} training images {where} "
                f"({per_class * max(blocks, 1)} per class), but the given images hold "
                f"{settings.n_images} per class for training; give more images, or fewer "
                f"values per image: {_FEWER_VALUES}"
            )
        raise ConfigError(
            f"estimator {estimator.name} with p = {p} (the bound of the structural rank) needs "
            f"at least {needed} images {where} (n_images >= {per_class * max(blocks, 1)} per "
            f"class); got n_images={settings.n_images}"
        )


#: What reduces p for given images (whose pixels are theirs): channels, or a smaller region.
_FEWER_VALUES = "channels (e.g. channels=laguerre_gauss) or a region of interest (e.g. roi=8)"


def _given_images(observer: Observer) -> bool:
    """Whether the run reads the user's own images (``experiment=user_images``), whose count
    is theirs and whose covariance has no analytic form."""
    return type(observer.background).__name__ == "UserImages"


def _check_source(settings: RunSettings, observer: Observer) -> None:
    """Finite sources (stored volumes): enough class blocks and volumes per block."""
    background = observer.background
    needed = sorted(observer.class_streams.values())
    if observer.needs_training:
        from torchstereo.config import TRAINING_STREAMS

        needed = sorted({*needed, *TRAINING_STREAMS})
    if background.streams is not None and needed[-1] >= background.streams:
        raise ConfigError(
            f"class streams {needed} need background.streams >= {needed[-1] + 1} "
            f"(the file is split into {background.streams} blocks)"
        )
    available = background.n_per_stream
    if available is not None and settings.n_images > available:
        raise ConfigError(
            f"n_images={settings.n_images} but the background holds {available} volumes per class; "
            f"set n_images <= {available}"
        )


def check_memory(settings: RunSettings, observer: Observer, *, matrices: int, p: int) -> None:
    budget = float(settings.max_covariance_gb) * 1e9
    need = matrices * p * p * 8
    if need > budget and _given_images(observer):
        raise ConfigError(
            f"{observer.name}: p = {p} values per image means {matrices} float64 matrices of "
            f"{p * p * 8 / 1e9:.1f} GB ({need / 1e9:.1f} GB > max_covariance_gb="
            f"{settings.max_covariance_gb}); reduce p with {_FEWER_VALUES}, or raise "
            "max_covariance_gb if the machine has the memory"
        )
    if need > budget:
        raise ConfigError(
            f"{observer.name}: p = {p} pixels means {matrices} float64 matrices of "
            f"{p * p * 8 / 1e9:.1f} GB ({need / 1e9:.1f} GB > max_covariance_gb="
            f"{settings.max_covariance_gb}); set a region of interest (e.g. roi=8), use the "
            "analytic path (estimator=theoretical) where the background allows it, or raise "
            "max_covariance_gb if the machine has the memory"
        )


# ------------------------------------------------------------------------ given images
#: The layouts of a given stack (torchstereo.images.stacks.LAYOUTS), in the order of the docs.
IMAGE_LAYOUTS = ("images", "views", "volumes")


def command_line_spelling(key: str, value: str | None = None) -> str:
    """``images.layout`` / ``images.layout=views``: a setting as the command line writes it."""
    return f"images.{key}" if value is None else f"images.{key}={value}"


def python_spelling(key: str, value: str | None = None) -> str:
    """``layout`` / ``layout="views"``: the same setting as ``observe()`` takes it."""
    return key if value is None else f'{key}="{value}"'


def check_given_images(settings, spell=command_line_spelling) -> None:
    """The settings of given images (``images.*`` of ``experiment=user_images``; the keyword
    arguments of ``observe()``), checked before any file is read past its header: both classes
    set, a known layout, and a layout that fits the stack's shape. ``spell`` writes a setting
    in the caller's syntax, so that each front door's messages say what to type there."""
    from omegaconf import OmegaConf

    def value(key: str):
        if OmegaConf.is_config(settings) and OmegaConf.is_missing(settings, key):
            return None
        return settings.get(key)

    python = spell is python_spelling
    unset, sources = ("None", "an array, file, folder or pattern") if python else (
        "null", "a file, folder or pattern")  # fmt: skip
    for cls in ("absent", "present"):
        given = value(cls)
        if given is None or (isinstance(given, str) and given in ("", "???")):
            raise ConfigError(
                f"{spell(cls)} is not set: give the signal-{cls} images as {sources} "
                f"({spell(cls, 'PATH')})"
            )
    layout = value("layout")
    if layout is not None and layout not in IMAGE_LAYOUTS:
        raise ConfigError(
            f"{spell('layout')} must be one of {', '.join(IMAGE_LAYOUTS)} (or {unset}: images "
            f"for (N, H, W) stacks), got {layout!r}"
        )
    if layout in ("views", "volumes"):
        from torchstereo.images.stacks import ImageStack

        for cls in ("absent", "present"):
            if not isinstance(value(cls), str | os.PathLike):
                continue  # an array in memory: its own reader checks its axes
            try:
                stack = ImageStack(str(value(cls)), dataset=value("dataset"), name=cls)
            except ValueError:  # a 4-D stack (the layout is needed) or unreadable: read later
                continue
            shape = (stack.n, *stack.item_shape)
            item = "(N, V, H, W): N sets of V views" if layout == "views" else "(N, D, H, W)"
            raise ConfigError(
                f"{spell('layout', layout)} reads a 4-D stack {item}, but {value(cls)} holds "
                f"a 3-D stack {shape}: {shape[0]} images of {shape[1]} × {shape[2]}; leave "
                f"{spell('layout')} unset ({unset}) to read them as images, or save the "
                f"{'views of each item' if layout == 'views' else 'volumes'} along a 4th axis"
            )


# ------------------------------------------------------------------------ what runs
def run_summary(settings: RunSettings, fabric, points: list, out) -> str:
    """One line, logged before the work starts, that says what is about to run: the observer,
    the images per class, p, the estimator, the device (``fabric``: the run's fabric node)
    and the run folder."""
    point = points[0]
    accelerator, devices = str(fabric.get("accelerator", "auto")), fabric.get("devices", 1)
    if accelerator == "auto":
        import torch

        accelerator = "cuda" if torch.cuda.is_available() else "cpu"
    device = accelerator if str(devices) in ("1", "None") else f"{devices} × {accelerator}"
    count = (
        f"{settings.n_images:,} images per class"
        if point.estimator.classes
        else "no images (analytic moments)"
    )
    grid = f", {len(points)} grid points" if len(points) > 1 else ""
    return (
        f"{point.observer.name}: {count}, p = {point.observer.p}{grid}, "
        f"{point.estimator.name} estimator, on {device}; run folder {out}"
    )

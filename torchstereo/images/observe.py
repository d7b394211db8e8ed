"""``observe(absent, present)``: the project's observers on the user's own images, in one call.

The same observer, moments, estimator and decision pass as ``python -m torchstereo
experiment=user_images images.absent=… images.present=…``, with the images given as arrays,
tensors or paths. Without ``output_dir`` everything stays in memory
(:class:`~torchstereo.experiment.Experiment`): the stages are built from the arguments and the
stages' own files, with no run configuration (no Hydra), and nothing is written; with it, the
run folder of the command line is written and read back. Both give the same numbers.
"""

from __future__ import annotations

import functools
import os
import pickle
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ObserveResult", "observe", "observe_locations"]

#: The observers: Hotelling (on the pixels or channel outputs) and the non-prewhitening
#: matched filter with and without an eye filter.
OBSERVERS = ("hotelling", "npwe", "npw")

#: Readouts by name: the project's channel sets (conf/channels) and the pixels themselves.
CHANNELS = (
    "laguerre_gauss", "gabor", "sparse_dog", "dense_dog", "sscho", "vcho", "mscho_a",
    "mscho_b", "mscho_c",
)  # fmt: skip


@dataclass
class ObserveResult:
    """What :func:`observe` measured on one split of the images.

    ``snr`` holds the Hotelling estimate on the training images (the ``/snr`` attributes:
    ``snr``, ``ci_low``, ``ci_high``, ``auc_from_snr`` = Φ(SNR/√2) and its interval, ``rank``,
    …); ``decision`` the test images' empirical ``auc`` (Mann–Whitney) with ``ci_low``,
    ``ci_high``, the decision-variable SNR of the test images ``snr_test`` and its
    ``auc_from_snr_test``, the split and the counts (:attr:`auc` is ``decision["auc"]``);
    ``t_absent`` and ``t_present`` the decision variables of the test images; ``roc`` the
    empirical curve ``(fpr, tpr, threshold)``; ``template`` the Hotelling template over the data
    vector (pixels or channel outputs); ``template_image`` the template in image space, item
    shaped (``U w`` with channels); ``channel_matrix`` U ``(pixels, outputs)`` (``None`` for the
    pixels); ``split`` the positions in each given stack of the training and test images of
    each class; ``path`` the results.h5 kept (``None`` unless ``output_dir`` was given).

    With ``n_splits = K > 1`` the fields are those of split 0, ``splits`` holds the K results
    and ``study`` the mean, SD and interval over the splits (:func:`repeated_split_summary`).
    """

    snr: dict[str, Any]
    decision: dict[str, Any]
    t_absent: np.ndarray = field(repr=False)
    t_present: np.ndarray = field(repr=False)
    roc: tuple[np.ndarray, np.ndarray, np.ndarray] = field(repr=False)
    template: np.ndarray = field(repr=False)
    template_image: np.ndarray | None = field(default=None, repr=False)
    channel_matrix: np.ndarray | None = field(default=None, repr=False)
    split: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    path: Path | None = None
    splits: list[ObserveResult] = field(default_factory=list, repr=False)
    study: dict[str, Any] | None = None
    influence: tuple[np.ndarray | None, np.ndarray | None] | None = field(default=None, repr=False)

    @property
    def auc(self) -> float:
        """The empirical AUC of the test images."""
        return float(self.decision["auc"])

    def to_imrmc(
        self, path: str | os.PathLike, *, reader: str = "torchstereo", modality: str = "images"
    ) -> Path:
        """The test decision variables as an iMRMC input file (one reader, one modality; the
        cases named by their positions in the given stacks); with repeated splits, split 0."""
        from torchstereo.io.imrmc import write_imrmc

        return write_imrmc(
            path, {modality: (self.t_absent, self.t_present)}, reader=reader,
            case_ids=_case_ids(self),
            description="torchstereo model observer: test decision variables",
        )  # fmt: skip

    def to_frame(self):
        """A pandas DataFrame with one row per split (pandas is an optional dependency:
        ``pip install 'torchstereo[tables]'``)."""
        splits = self.splits or [self]
        return _frame([{"split_index": k, **_row(r)} for k, r in enumerate(splits)])


def observe(
    absent,
    present,
    *,
    test=None,
    n_splits: int = 1,
    observer: str = "hotelling",
    channels: str | dict | None = None,
    layout: str | None = None,
    split: str | None = None,
    test_fraction: float = 0.5,
    level: float = 0.95,
    signal=None,
    dataset: str | None = None,
    auc_interval: str = "delong",
    n_images: int | None = None,
    seed: int = 0,
    batch_size: int = 500,
    output_dir: str | os.PathLike | None = None,
    overrides: tuple[str, ...] | list[str] = (),
    eye_filter: dict | None = None,
    roi: int | tuple[int, int] | None = None,
    center: tuple[float, float] | None = None,
    _paired: bool = False,
) -> ObserveResult:
    """Detectability of the signal in the user's images: SNR, AUC and ROC.

    Args:
        absent, present: the two classes: NumPy arrays, torch tensors or paths (``.npy``,
            ``.npz``, HDF5, NIfTI, multi-page TIFF, a folder or glob of PNG/TIFF files), of 2D
            images ``(N, H, W)``, view sets ``(N, V, H, W)`` (stereo pairs left first) or volumes
            ``(N, D, H, W)``; the classes may differ in N (each trains on all of its own), not in
            shape.
        test: ``(absent_test, present_test)``: train on ``absent``/``present`` and test on these
            (``split`` is then ``"given"``).
        n_splits: K seeded random holdout splits (like readers of a study); the result holds
            each and their mean, SD and an interval for the mean that accounts for the overlap
            of the splits.
        observer: ``"hotelling"``, the Hotelling observer on the data vector: the pixels, or
            with ``channels`` the channel outputs (a channelized Hotelling observer);
            ``"npwe"``, the non-prewhitening matched filter with an eye filter (LCD_CT's NPWE:
            template ``Re F⁻¹[E²·FΔ̂]`` from the training class means,
            :func:`torchstereo.channels.npwe_template`), or ``"npw"`` without the eye filter.
            Its SNR is that of the one template output on the training images.
        roi: the region of interest the observer sees: ``n`` (n × n pixels of every view),
            ``(rows, cols)``, or ``None`` for the whole image; its channels are built for it.
        center: ``(row, col)`` in pixels where the region of interest (and so its channels)
            is centred, e.g. a lesion's location; ``None``: the centre of the image. Several
            lesions of a truth mask: :func:`observe_locations`.
        eye_filter: the keys of :func:`torchstereo.channels.eye_filter_2d` for ``"npwe"``
            (``pixel_size`` in mm, ``mm_per_degree``, ``exponent``, ``c``); LCD_CT's display
            by default.
        channels: ``None`` (the pixels), a channel set of the project (:data:`CHANNELS`:
            Laguerre–Gauss on each view, dense DoG with internal noise, the Platiša designs on
            volumes), or a dict ``{"kind": "laguerre_gauss", "n_channels": 10, "width": 8.0}``
            of that set's keys.
        layout: ``"images"``, ``"views"`` or ``"volumes"``; needed for 4-D stacks.
        split: ``"holdout"`` (the default without ``test``: a seeded ``test_fraction`` of each
            class tests the template trained on the rest), ``"resubstitution"`` (every image
            trains and tests: the AUC is optimistic) or ``"given"`` (with ``test``).
        test_fraction: the held-out fraction of each class, in (0, 1).
        level: confidence level of every interval.
        signal: ``None`` (Δ estimated from the class means: the unknown-means estimator) or the
            known Δ (an image, an item-shaped array, or a signal config such as
            ``{"kind": "gaussian2d", "amplitude": 0.5, "variance": 4}``): the known-difference
            estimator.
        dataset: the array or dataset inside both files (``.npz``, HDF5).
        auc_interval: ``"delong"`` or ``"bootstrap"``.
        n_images: training images per class at most (``None``: all).
        seed: the holdout permutation (and any display or internal noise).
        batch_size: images per batch.
        output_dir: write the run folder (results.h5, roc.csv) there, as the command line does
            (``split-<k>`` subfolders for repeated splits); ``None``: everything in memory.
        overrides: further config overrides (``"display=quantize"``,
            ``"estimator.pinv.atol=1e-4"``). Overrides, like ``output_dir``, are the command
            line's vocabulary: with them the run's configuration is composed (Hydra, once per
            set of choices and overrides per process); without them nothing is composed.

    Precision: float64 images (and integers wider than 16 bits) are read and processed in
    float64 up to the channel outputs or the pixel moments; every other type is exact in
    float32, in which they are read. The moments are float64 in every case.

    Returns:
        :class:`ObserveResult`.

    Raises:
        ValueError (:class:`~torchstereo.config.ConfigError`): bad input, one line, before any
        image is read for the moments.

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> absent = rng.normal(size=(400, 8, 8)).astype(np.float32)
        >>> present = (rng.normal(size=(400, 8, 8)) + 0.2).astype(np.float32)
        >>> r = observe(absent, present)
        >>> r.snr["ci_low"] < r.snr["snr"] < r.snr["ci_high"], 0.5 < r.auc <= 1
        (True, True)
    """
    from torchstereo.config import ConfigError
    from torchstereo.engine.checks import check_given_images, python_spelling

    given = {"absent": absent, "present": present, "layout": layout, "dataset": dataset}
    check_given_images(given, python_spelling)
    options = _checked_options(
        observer=observer, channels=channels, split=split, test=test, n_splits=n_splits,
        eye_filter=eye_filter,
        auc_interval=auc_interval, seed=seed, batch_size=batch_size, n_images=n_images,
        overrides=overrides,
    )  # fmt: skip
    # the run folder records its configuration, and overrides are its vocabulary: composed;
    # otherwise the stages are built from the arguments and the stages' own files
    composed = output_dir is not None or bool(options["overrides"])
    if composed:
        cfg = _config(
            options, absent=absent, present=present, test=test, layout=layout,
            dataset=dataset, test_fraction=test_fraction, level=level, signal=signal,
            n_images=options["n_images"], roi=roi, center=center,
        )  # fmt: skip
    else:
        roi_value = None if roi is None else _roi_value(roi)
    background = _background(
        absent, present, test=test, layout=layout, dataset=dataset, split=options["split"],
        test_fraction=test_fraction, seed=options["seed"],
    )  # fmt: skip
    if _same_source(absent, present):
        raise ConfigError(
            "absent and present are the same images: the two classes must be different "
            "images (one without the signal, one with it)"
        )
    results = []
    for index in range(options["n_splits"]):
        images = background if index == 0 else background.with_split(index)
        if not composed:
            point = _typed_point(
                options, images, signal=signal, layout=layout, level=level, roi=roi_value,
                center=center,
            )  # fmt: skip
            results.append(_in_memory(point, level=level, interval=auc_interval, paired=_paired))
            continue
        stages = _stages(images, signal)
        if options["observer"] != "hotelling":
            stages["channels"] = _npwe_readout(images, options)
        point_cfg = _copy(cfg) if index < options["n_splits"] - 1 else cfg
        if output_dir is None:
            point = _built_point(point_cfg, stages)
            results.append(_in_memory(point, level=level, interval=auc_interval, paired=_paired))
        else:
            out = Path(output_dir) if options["n_splits"] == 1 else Path(output_dir)
            if options["n_splits"] > 1:
                out = out / f"split-{index}"
                point_cfg.images.split_index = index
            results.append(_in_folder(point_cfg, stages, out))
    if len(results) == 1:
        return results[0]
    return replace(results[0], splits=results, study=repeated_split_summary(results, level=level))


def observe_locations(absent, present, mask, *, roi, **observe_kwargs) -> dict[int, ObserveResult]:
    """:func:`observe` at each lesion of a truth mask, as LCD_CT's ``measure_LCD`` does.

    ``mask``: an ``(H, W)`` integer image, 0 for the background and one label per lesion (a
    boolean mask is one lesion); ``roi``: the region of interest centred at each lesion (its
    centroid, in pixels). Returns ``{label: ObserveResult}`` in label order, every location on
    the same split of the images.
    """
    from torchstereo.config import ConfigError

    labels = np.asarray(mask)
    if labels.ndim != 2 or labels.dtype.kind not in "biu":
        raise ConfigError(
            f"mask must be an integer or boolean image (H, W) with 0 for the background; got "
            f"{labels.dtype} of shape {labels.shape}"
        )
    found = [int(v) for v in np.unique(labels) if v != 0]
    if not found:
        raise ConfigError("mask holds no lesion: every pixel is 0")
    results = {}
    for label in found:
        rows, cols = np.nonzero(labels == label)
        centre = (float(rows.mean()), float(cols.mean()))
        results[label] = observe(absent, present, roi=roi, center=centre, **observe_kwargs)
    return results


def _roi_value(roi) -> int | list[int]:
    from torchstereo.config import ConfigError

    if isinstance(roi, int | np.integer) and not isinstance(roi, bool):
        return int(roi)
    try:
        values = [_whole("roi", r, minimum=1) for r in roi]
    except TypeError:
        values = []
    if len(values) != 2:
        raise ConfigError(f"roi must be an integer n or (rows, cols), got {roi!r}")
    return values


# ---------------------------------------------------------------------- the two sinks
def _in_memory(point, *, level: float, interval: str, paired: bool = False) -> ObserveResult:
    """The observer on the images in memory (:class:`~torchstereo.experiment.Experiment`);
    ``paired``: keep the per-image influence values that pair it with another modality."""
    from torchstereo.engine.loop import verify_inputs
    from torchstereo.engine.outputs import expand_identical_views, snr_attrs
    from torchstereo.experiment import Experiment, plain_attrs
    from torchstereo.images.decision import decision_attrs
    from torchstereo.stats.roc import roc_curve

    settings = point.settings
    experiment = Experiment(point, seed=settings.seed, batch_size=settings.batch_size)
    moments = experiment.moments(settings.n_images)
    result = experiment.estimate(moments)
    decided = experiment.decide(result.template, level=float(level), interval=interval)
    background = point.observer.background
    decision = plain_attrs(decision_attrs(decided["summary"], background))
    influence = experiment.influence(result, moments) if paired else None
    verify_inputs([point])  # files edited while they were read give no number
    reported = expand_identical_views(point.observer, result)
    t_absent, t_present = decided["t_absent"], decided["t_present"]
    return ObserveResult(
        snr=plain_attrs(snr_attrs(reported)),
        decision=decision,
        t_absent=t_absent,
        t_present=t_present,
        roc=roc_curve(t_absent, t_present),
        template=reported.template.detach().cpu().numpy(),
        **_image_space(point.observer, reported.template),
        split=_split_positions(background),
        influence=influence,
    )


def _in_folder(cfg, stages: dict, out: Path) -> ObserveResult:
    """The run folder of the command line, written in ``out`` and read back."""
    from torchstereo.io.results import read_results
    from torchstereo.runner import run
    from torchstereo.stats.roc import roc_curve

    result = run(cfg, output_dir=out, stages=stages)
    stored = read_results(result.path)
    t_absent, t_present = stored["decision/t_absent"], stored["decision/t_present"]
    template = np.asarray(stored["template"])
    image = stored.get("template_image")  # (views, H, W), written beside the template
    if image is not None and stages["background"].layout == "images":
        image = image[0]
    return ObserveResult(
        snr=stored["snr"],
        decision=stored["decision"],
        t_absent=t_absent,
        t_present=t_present,
        roc=roc_curve(t_absent, t_present),
        template=template,
        template_image=image,
        channel_matrix=stored.get("channel_matrix"),
        split=_split_positions(stages["background"]),
        path=result.path,
    )


def _image_space(observer, template) -> dict[str, Any]:
    """The channel matrix U and the template in image space (U w, or w itself), item shaped
    (an image ``(H, W)`` for a stack of 2D images)."""
    image = observer.template_image(np.asarray(template))
    u = observer.channel_matrix()
    if image is not None and getattr(observer.background, "layout", None) == "images":
        image = image[0]
    return {
        "template_image": None if image is None else image.numpy(),
        "channel_matrix": None if u is None else u.numpy(),
    }


def _split_positions(background) -> dict[str, np.ndarray]:
    """Positions of the training and test images of each class in the given stacks."""
    return {
        f"{name}_{cls}": np.asarray(background.part(name, cls).positions)
        for name in ("train", "test")
        for cls in ("absent", "present")
    }


def repeated_split_summary(results: list[ObserveResult], *, level: float) -> dict[str, Any]:
    """Mean and SD over K splits of the training SNR, the test AUC and the test-set SNR, each
    with the corrected resampled t interval of its mean
    (:func:`torchstereo.stats.repeated_split_interval`)."""
    from torchstereo.stats import repeated_split_interval

    first = results[0]
    n_train = len(first.split["train_absent"]) + len(first.split["train_present"])
    n_test = len(first.split["test_absent"]) + len(first.split["test_present"])
    values = {
        "snr": [r.snr["snr"] for r in results],
        "auc": [r.decision["auc"] for r in results],
        "snr_test": [_test_snr(r.decision) for r in results],
    }
    study: dict[str, Any] = {"n_splits": len(results), "n_train": n_train, "n_test": n_test}
    for name, per_split in values.items():
        study[name] = {
            "values": np.asarray(per_split, dtype=float),
            **repeated_split_interval(per_split, n_train=n_train, n_test=n_test, level=level),
        }
    return study


def _test_snr(decision: dict) -> float:
    """The decision-variable SNR of the test images (named ``snr_test``, or ``snr`` in files
    written before the names were told apart)."""
    return float(decision.get("snr_test", decision.get("snr", np.nan)))


def _case_ids(result: ObserveResult) -> tuple[list[str], list[str]]:
    """The test cases named by their positions in each class's stack."""
    return (
        [f"absent{int(i)}" for i in result.split["test_absent"]],
        [f"present{int(i)}" for i in result.split["test_present"]],
    )


def _row(result: ObserveResult) -> dict[str, Any]:
    """One row of a table: the training estimate and the test figures of merit."""
    snr, decision = result.snr, result.decision
    return {
        "snr": snr["snr"], "snr_ci_low": snr["ci_low"], "snr_ci_high": snr["ci_high"],
        "ci_method": snr.get("ci_method"), "auc": decision["auc"],
        "auc_ci_low": decision["ci_low"], "auc_ci_high": decision["ci_high"],
        "snr_test": decision.get("snr_test", decision.get("snr")),
        "n_train_absent": snr["n_absent"], "n_train_present": snr["n_present"],
        "n_test_absent": decision["n_absent"], "n_test_present": decision["n_present"],
        "split": decision.get("split"),
    }  # fmt: skip


def _frame(rows: list[dict]):
    try:
        import pandas
    except ImportError:
        raise ImportError(
            "to_frame() needs pandas: pip install pandas (or 'torchstereo[tables]')"
        ) from None
    return pandas.DataFrame(rows)


# ---------------------------------------------------------------------- building the run
def _npwe_readout(background, options: dict):
    """The NPW(E) template as a one-output readout: ``w = Re F⁻¹[E²·FΔ̂]`` with Δ̂ the
    difference of the training class means (float64), as a whole-item channel."""
    import torch

    from torchstereo.channels import Channelizer, eye_filter_2d, npwe_template

    delta = _training_difference(background)
    eye = None
    if options["observer"] == "npwe":
        try:
            eye = eye_filter_2d(tuple(delta.shape[-2:]), **(options["eye_filter"] or {}))
        except (TypeError, ValueError) as error:
            from torchstereo.config import ConfigError

            raise ConfigError(f"eye_filter: {error}") from None
    template = npwe_template(torch.from_numpy(delta), eye)
    return Channelizer(channels=template[None])


def _training_difference(background) -> np.ndarray:
    """Δ̂ = mean of the present minus mean of the absent training images, float64 ``(V, H,
    W)``, read in blocks."""
    from torchstereo.volumes.base import CLASSES

    means = []
    for index, cls in enumerate(CLASSES):
        stack, positions = background.stacks[index], background.part("train", cls).positions
        total = np.zeros(background.shape, dtype=np.float64)
        step = max(1, stack.CHUNK_BYTES // (8 * stack.numel))
        for start in range(0, len(positions), step):
            block = stack.read(positions[start : start + step], dtype=np.float64)
            total += block.sum(axis=0)
        means.append(total / len(positions))
    return means[1] - means[0]


def _checked_options(**options) -> dict[str, Any]:
    """observe()'s own arguments, checked before anything is read (one line each)."""
    from torchstereo.config import ConfigError
    from torchstereo.images.stages import SPLITS

    if options["observer"] not in OBSERVERS:
        raise ConfigError(
            f"observer must be one of {OBSERVERS} (channels=… makes the Hotelling observer a "
            f"channelized one), got {options['observer']!r}"
        )
    if options["observer"] != "hotelling" and options["channels"] is not None:
        raise ConfigError(
            f"observer={options['observer']!r} is its own template; channels= applies to "
            "observer='hotelling' only"
        )
    if options["eye_filter"] is not None and options["observer"] != "npwe":
        raise ConfigError("eye_filter= applies to observer='npwe' only")
    options["seed"] = _whole("seed", options["seed"], minimum=0)
    options["batch_size"] = _whole("batch_size", options["batch_size"], minimum=1)
    options["n_splits"] = _whole("n_splits", options["n_splits"], minimum=1)
    if options["n_images"] is not None:
        options["n_images"] = _whole("n_images", options["n_images"], minimum=2)
    _refuse_owned_overrides(options["overrides"])
    split = options["split"]
    split = ("given" if options["test"] is not None else "holdout") if split is None else split
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {SPLITS} or None, got {split!r}")
    if (split == "given") != (options["test"] is not None):
        raise ConfigError(
            "test=(absent_test, present_test) gives the test images and makes split='given'; "
            f"got split={split!r} {'without' if options['test'] is None else 'with'} test images"
        )
    if options["n_splits"] > 1 and split != "holdout":
        raise ConfigError(
            f"n_splits={options['n_splits']} draws random holdout splits; it needs "
            f"split='holdout', got split={split!r}"
        )
    options["split"] = split
    if options["auc_interval"] not in ("delong", "bootstrap"):
        raise ConfigError(
            f"auc_interval must be 'delong' or 'bootstrap', got {options['auc_interval']!r}"
        )
    kind, keys = _channel_choice(options["channels"])
    options["channel_kind"], options["channel_keys"] = kind, keys
    return options


def _channel_choice(channels) -> tuple[str | None, dict[str, Any]]:
    from torchstereo.config import ConfigError

    if channels is None:
        return None, {}
    if isinstance(channels, dict):
        keys = dict(channels)
        kind = keys.pop("kind", "laguerre_gauss")
    else:
        kind, keys = channels, {}
    if kind not in CHANNELS:
        raise ConfigError(f"channels must be one of {CHANNELS} or None, got {kind!r}")
    return kind, keys


def _config(options: dict, **images) -> Any:
    """The run's configuration: the composed ``experiment=user_images`` (composed once per set
    of config choices and overrides, then copied) with observe()'s arguments set."""
    from omegaconf import open_dict

    names = ["experiment=user_images", "tensorboard=false", "progress=false"]
    if options["channel_kind"] is not None:
        names.append(f"channels={options['channel_kind']}")
    if images["signal"] is not None:
        names.append("estimator=known_difference")
    cfg = _composed(tuple(names), tuple(str(o) for o in options["overrides"]))
    with open_dict(cfg):
        if options["observer"] != "hotelling":  # (a readout of its own: in the fingerprint)
            cfg.observer.name = options["observer"].upper()
            if options["eye_filter"]:
                cfg.observer.eye_filter = dict(options["eye_filter"])
        cfg.images.absent = _describe(images["absent"])
        cfg.images.present = _describe(images["present"])
        test = images["test"]
        cfg.images.test_absent = None if test is None else _describe(test[0])
        cfg.images.test_present = None if test is None else _describe(test[1])
        cfg.images.layout = images["layout"]
        cfg.images.dataset = images["dataset"]
        cfg.images.split = options["split"]
        cfg.images.test_fraction = float(images["test_fraction"])
        cfg.images.auc_interval = options["auc_interval"]
        cfg.images.signal = _describe(images["signal"]) if images["signal"] is not None else None
        cfg.estimator.level = float(images["level"])
        cfg.seed = int(options["seed"])
        cfg.batch_size = int(options["batch_size"])
        cfg.n_images = images["n_images"]
        cfg.roi = None if images["roi"] is None else _roi_value(images["roi"])
        cfg.roi_center = None if images["center"] is None else [float(c) for c in images["center"]]
        for key, value in options["channel_keys"].items():
            cfg.channels[key] = value
    return cfg


def _composed(names: tuple[str, ...], overrides: tuple[str, ...]):
    """A fresh copy of the composed configuration (composed once per set of choices)."""
    return pickle.loads(_composed_bytes(names, overrides))


@functools.lru_cache(maxsize=16)
def _composed_bytes(names: tuple[str, ...], overrides: tuple[str, ...]) -> bytes:
    from torchstereo.config import compose

    return pickle.dumps(compose([*names, *overrides]))


def _copy(cfg):
    """An independent copy of a configuration (a pickle round trip: a quarter of the cost of
    rebuilding it from a container)."""
    return pickle.loads(pickle.dumps(cfg))


def _background(absent, present, **keys):
    from torchstereo.config import ConfigError
    from torchstereo.images.stages import UserImages

    try:
        sources = (absent, present, *(keys.get("test") or ()))
        files = any(isinstance(source, str | os.PathLike) for source in sources)
        # arrays are checked at once; files after the run's size checks, from their headers
        return UserImages(absent=absent, present=present, scan=not files, **keys)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _stages(background, signal) -> dict[str, Any]:
    stages: dict[str, Any] = {"background": background}
    if signal is not None:
        stages["signal"] = _in_data_signal(signal)
    return stages


def _built_point(cfg, stages: dict):
    """The one point of a composed configuration (the command line's path)."""
    from torchstereo.engine.grid import build_points

    return build_points(cfg, stages=stages)[0]


def _typed_point(options: dict, background, *, signal, layout, level, roi, center):
    """The point of observe()'s arguments, built without a run configuration: the given
    images, S = the identity, T from ``conf/display/identity.yaml``, the readout and the
    estimator from their own files (:func:`torchstereo.config.load_stage`), the run-level
    values from ``conf/experiment/user_images.yaml``; checked as a run checks its points."""
    from torchstereo.config import ConfigError, instantiate_node, load_stage
    from torchstereo.engine import checks
    from torchstereo.engine.grid import check_points
    from torchstereo.engine.points import GridPoint
    from torchstereo.images.stages import GivenViews
    from torchstereo.observer import Observer
    from torchstereo.settings import RunSettings

    experiment = _user_images_experiment()
    n_images = options["n_images"]
    settings = RunSettings.from_config(experiment).replace(
        n_images=background.n_per_stream if n_images is None else n_images,
        seed=options["seed"], batch_size=options["batch_size"],
        auc_interval=options["auc_interval"], tensorboard=False, progress=False,
    )  # fmt: skip
    checks.check_running_points(settings)
    known = signal is not None
    estimator_node = load_stage("estimator", "known_difference" if known else "unknown_means")
    estimator_node.level = float(level)
    estimator = instantiate_node(estimator_node)
    name = str(experiment.observer.name)
    if options["observer"] != "hotelling":
        name, readout = options["observer"].upper(), _npwe_readout(background, options)
    else:
        readout = _channel_spec(options, signal)
    try:
        observer = Observer.from_stages(
            name=name, background=background, signal=_in_data_signal(signal),
            renderer=GivenViews(layout=layout),
            display=instantiate_node(load_stage("display", "identity")),
            readout=readout, roi=roi, roi_center=center,
        )  # fmt: skip
    except ValueError as error:
        raise ConfigError(str(error)) from None
    checks.check_point(settings, observer, estimator)
    point = GridPoint("", None, observer, estimator, None, settings)
    check_points(settings, [point])
    return point


def _channel_spec(options: dict, signal):
    """The readout spec of ``channels=``: its set's file with the given keys set."""
    from torchstereo.config import instantiate_node, load_stage
    from torchstereo.observer import auto_width_variance

    if options["channel_kind"] is None:
        return None
    node = load_stage("channels", options["channel_kind"])
    for key, value in options["channel_keys"].items():
        node[key] = value
    spec = instantiate_node(node)
    if getattr(spec, "width", None) == "auto":
        variance = signal.get("variance") if isinstance(signal, Mapping) else None
        spec = spec.for_signal(variance=auto_width_variance(variance))
    return spec


def _in_data_signal(signal):
    from omegaconf import OmegaConf

    from torchstereo.images.stages import InDataSignal

    return InDataSignal(OmegaConf.to_container(signal) if OmegaConf.is_config(signal) else signal)


def _user_images_experiment():
    """``conf/experiment/user_images.yaml`` as written."""
    from torchstereo.config import load_stage

    return load_stage("experiment", "user_images")


#: Config keys that observe() sets from its own arguments: an override of one would be
#: overwritten, so it is refused with the argument to use instead.
OWNED_KEYS = {
    "seed": "seed", "batch_size": "batch_size", "n_images": "n_images",
    "estimator.level": "level", "images": "absent/present/layout/dataset/split/…",
    "roi": "roi", "roi_center": "center",
}  # fmt: skip


def _whole(name: str, value, *, minimum: int) -> int:
    """``value`` as an int ≥ ``minimum``; a fraction or a bool is refused, not truncated."""
    from torchstereo.config import ConfigError

    number = value.item() if isinstance(value, np.generic) else value
    if isinstance(number, bool) or not isinstance(number, int | float):
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if isinstance(number, float) and not number.is_integer():
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if int(number) < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(number)


def _refuse_owned_overrides(overrides) -> None:
    from torchstereo.config import ConfigError

    for override in overrides:
        key = str(override).split("=", 1)[0].lstrip("+~")
        for owned, argument in OWNED_KEYS.items():
            if key == owned or key.startswith(f"{owned}."):
                raise ConfigError(
                    f"overrides={[str(override)]!r}: {key} is set by observe()'s own "
                    f"argument ({argument}=…), which would overwrite it; pass it there"
                )


def _same_source(absent, present) -> bool:
    """The two classes name the same data: the same object, the same file, or arrays of one
    shape over the same memory (a view such as ``a[:]``)."""
    if absent is present:
        return True
    if isinstance(absent, str | os.PathLike) and isinstance(present, str | os.PathLike):
        return Path(absent).resolve() == Path(present).resolve()
    if isinstance(absent, np.ndarray) and isinstance(present, np.ndarray):
        return absent.shape == present.shape and bool(np.shares_memory(absent, present))
    return False


def _describe(source) -> Any:
    """A path as a string; an array or tensor by its shape and type (the config records it,
    the content fingerprint identifies it)."""
    if isinstance(source, str | os.PathLike):
        return str(source)
    if isinstance(source, dict):
        return source
    shape = tuple(getattr(source, "shape", ()))
    return f"<{type(source).__name__} {shape} {getattr(source, 'dtype', '')}>"

"""``observe(absent, present)``: the project's observers on the user's own images, in one call.

The same run as ``python -m torchstereo experiment=user_images images.absent=… images.present=…``
(the Observer, the streaming moments, the estimator, the decision pass), with the images given
as arrays, tensors or paths and the result returned in memory.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ObserveResult", "observe"]

#: Readouts by name: the project's channel sets (conf/channels) and the pixels themselves.
CHANNELS = ("laguerre_gauss", "dense_dog", "sscho", "vcho", "mscho_a", "mscho_b", "mscho_c")


@dataclass
class ObserveResult:
    """What :func:`observe` measured.

    ``snr`` holds the Hotelling estimate on the training images (the ``/snr`` attributes:
    ``snr``, ``ci_low``, ``ci_high``, ``auc`` = Φ(SNR/√2) and its interval, ``rank``, …);
    ``decision`` the test images' empirical AUC (Mann–Whitney) with its interval, the
    decision-variable SNR and its Φ(SNR/√2), the split and the counts; ``t_absent`` and
    ``t_present`` the decision variables; ``roc`` the empirical curve ``(fpr, tpr, threshold)``;
    ``template`` the Hotelling template over the data vector (pixels or channel outputs);
    ``path`` the results.h5 kept (``None`` unless ``output_dir`` was given).
    """

    snr: dict[str, Any]
    decision: dict[str, Any]
    t_absent: np.ndarray = field(repr=False)
    t_present: np.ndarray = field(repr=False)
    roc: tuple[np.ndarray, np.ndarray, np.ndarray] = field(repr=False)
    template: np.ndarray = field(repr=False)
    path: Path | None = None

    @property
    def auc(self) -> float:
        """The empirical AUC of the test images."""
        return float(self.decision["auc"])


def observe(
    absent,
    present,
    *,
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
) -> ObserveResult:
    """Detectability of the signal in the user's images: SNR, AUC and ROC.

    Args:
        absent, present: the two classes: NumPy arrays, torch tensors or paths (``.npy``,
            ``.npz``, HDF5, NIfTI, multi-page TIFF, a folder or glob of PNG/TIFF files), of 2D
            images ``(N, H, W)``, view sets ``(N, V, H, W)`` (stereo pairs left first) or volumes
            ``(N, D, H, W)``; the classes may differ in N, not in shape.
        observer: ``"hotelling"``, the Hotelling observer on the data vector: the pixels, or
            with ``channels`` the channel outputs (a channelized Hotelling observer).
        channels: ``None`` (the pixels), a channel set of the project (:data:`CHANNELS`:
            Laguerre–Gauss on each view, dense DoG with internal noise, the Platiša designs on
            volumes), or a dict ``{"kind": "laguerre_gauss", "n_channels": 10, "width": 8.0}``
            of that set's keys.
        layout: ``"images"``, ``"views"`` or ``"volumes"``; needed for 4-D stacks.
        split: ``"holdout"`` (the default, ``None``: a seeded ``test_fraction`` of each class
            tests the template trained on the rest) or ``"resubstitution"`` (every image trains
            and tests: the AUC is optimistic).
        test_fraction: the held-out fraction of each class, in (0, 1).
        level: confidence level of every interval.
        signal: ``None`` (Δ estimated from the class means: the unknown-means estimator) or the
            known Δ (an image, an item-shaped array, or a signal config such as
            ``{"kind": "gaussian2d", "amplitude": 0.5, "variance": 4}``): the known-difference
            estimator.
        dataset: the array or dataset inside both files (``.npz``, HDF5).
        auc_interval: ``"delong"`` or ``"bootstrap"``.
        n_images: training images per class (``None``: all).
        seed: the holdout permutation (and any display or internal noise).
        batch_size: images per batch.
        output_dir: keep the run folder (results.h5, roc.csv) there; ``None``: a temporary one.
        overrides: further config overrides (``"display=quantize"``,
            ``"estimator.pinv.atol=1e-4"``).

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
    from omegaconf import OmegaConf, open_dict

    from torchstereo.config import ConfigError, compose
    from torchstereo.images.stages import SPLITS, UserImages
    from torchstereo.io.results import read_results
    from torchstereo.runner import run
    from torchstereo.stats.roc import roc_curve

    if observer != "hotelling":
        raise ConfigError(
            f"observer must be 'hotelling' (channels=… makes it a channelized Hotelling "
            f"observer), got {observer!r}"
        )
    seed = _whole("seed", seed, minimum=0)
    batch_size = _whole("batch_size", batch_size, minimum=1)
    if n_images is not None:
        n_images = _whole("n_images", n_images, minimum=1)
    _refuse_owned_overrides(overrides)
    split = "holdout" if split is None else split
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {SPLITS} or None, got {split!r}")
    if auc_interval not in ("delong", "bootstrap"):
        raise ConfigError(f"auc_interval must be 'delong' or 'bootstrap', got {auc_interval!r}")
    names = ["experiment=user_images", "tensorboard=false", "progress=false"]
    channel_keys: dict[str, Any] = {}
    if channels is not None:
        if isinstance(channels, dict):
            channel_keys = dict(channels)
            kind = channel_keys.pop("kind", "laguerre_gauss")
        else:
            kind = channels
        if kind not in CHANNELS:
            raise ConfigError(f"channels must be one of {CHANNELS} or None, got {kind!r}")
        names.append(f"channels={kind}")
    if signal is not None:
        names.append("estimator=known_difference")
    cfg = compose([*names, *overrides])
    with open_dict(cfg):
        cfg.images.absent = _describe(absent)
        cfg.images.present = _describe(present)
        cfg.images.layout = layout
        cfg.images.dataset = dataset
        cfg.images.split = split
        cfg.images.test_fraction = float(test_fraction)
        cfg.images.auc_interval = auc_interval
        cfg.images.signal = _describe(signal) if signal is not None else None
        cfg.estimator.level = float(level)
        cfg.seed = int(seed)
        cfg.batch_size = int(batch_size)
        cfg.n_images = n_images
        for key, value in channel_keys.items():
            cfg.channels[key] = value
    try:
        background = UserImages(
            absent=absent,
            present=present,
            layout=layout,
            dataset=dataset,
            split=split,
            test_fraction=test_fraction,
            seed=seed,
        )
    except ValueError as error:
        raise ConfigError(str(error)) from None
    if _same_source(absent, present):
        raise ConfigError(
            "absent and present are the same images: the two classes must be different "
            "images (one without the signal, one with it)"
        )
    stages = {"background": background}
    if signal is not None:
        from torchstereo.images.stages import InDataSignal

        given = OmegaConf.to_container(signal) if OmegaConf.is_config(signal) else signal
        stages["signal"] = InDataSignal(given)
    keep = output_dir is not None
    with tempfile.TemporaryDirectory(prefix="torchstereo-observe-") as scratch:
        out = Path(output_dir) if keep else Path(scratch)
        result = run(cfg, output_dir=out, stages=stages)
        stored = read_results(result.path)
    t_absent, t_present = stored["decision/t_absent"], stored["decision/t_present"]
    return ObserveResult(
        snr=stored["snr"],
        decision=stored["decision"],
        t_absent=t_absent,
        t_present=t_present,
        roc=roc_curve(t_absent, t_present),
        template=np.asarray(stored["template"]),
        path=result.path if keep else None,
    )


#: Config keys that observe() sets from its own arguments: an override of one would be
#: overwritten, so it is refused with the argument to use instead.
OWNED_KEYS = {
    "seed": "seed", "batch_size": "batch_size", "n_images": "n_images",
    "estimator.level": "level", "images": "absent/present/layout/dataset/split/…",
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

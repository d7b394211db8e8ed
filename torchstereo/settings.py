"""The run's own settings, typed: how many images, in which batches, checkpointed how often.

The stages (volumes, S, T, readout, estimator) are built from their config nodes; what is left
of a configuration is the run's settings, read once into a :class:`RunSettings` by the runner
(:meth:`RunSettings.from_config`) and passed down: the streaming loop, the passes over it and
the outputs take these fields, never the raw configuration. Each field declares its unit, its
allowed values, its meaning and its check once (``field(metadata=…)``): a settings object that
exists holds valid values (one :class:`~torchstereo.errors.ConfigError` line otherwise, before
torch is loaded), and the configuration reference (``python -m torchstereo.docs``,
docs/config.md and ``--help``) reads the same metadata.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from torchstereo.errors import ConfigError

__all__ = ["RunSettings", "setting_docs"]


def _setting(
    default: Any, unit: str, allowed: str, doc: str | None = None, *, check: str, **kw
) -> Any:
    """A field with its unit, allowed values, meaning (``None``: the YAML's own comment) and
    check (a name of :data:`CHECKS`)."""
    metadata = {"unit": unit, "allowed": allowed, "doc": doc, "check": check}
    if isinstance(default, list | tuple):
        return field(default_factory=lambda: tuple(default), metadata=metadata, **kw)
    return field(default=default, metadata=metadata, **kw)


@dataclass(frozen=True)
class RunSettings:
    """The run-level keys of ``conf/config.yaml``, each checked when the settings are made."""

    n_images: int | None = _setting(
        30000,
        "images per class",
        "integer ≥ 2 (and enough for the rank: p + 4); null: every image a stored source holds",
        check="images",
    )
    seed: int = _setting(0, "", "integer ≥ 0", check="seed")
    batch_size: int = _setting(500, "volumes", "integer ≥ 1", check="count>=1")
    max_covariance_gb: float = _setting(2.0, "GB (10⁹ bytes)", "number > 0", check="gb")
    max_memory_gb: float | None = _setting(
        None, "GB (10⁹ bytes)", "null or number > 0", check="gb_or_null"
    )
    samples_to_save: int = _setting(4, "images per class", "integer ≥ 0", check="count>=0")
    log_every: int = _setting(
        10000, "images per class", "integer ≥ 0 (0: no running points)", check="count>=0"
    )
    report_at: tuple[int, ...] = _setting(
        (), "images per class", "list of integers in [2, n_images]", check="report_at"
    )
    checkpoint_every: int = _setting(10, "batches", "integer ≥ 1", check="count>=1")
    tensorboard: bool = _setting(
        True, "", "true | false", "write TensorBoard events in <run dir>/tensorboard", check="bool"
    )
    progress: bool = _setting(
        True, "", "true | false", "show a progress bar of the images streamed", check="bool"
    )
    resume: bool = _setting(True, "", "true | false", check="bool")
    force: bool = _setting(False, "", "true | false", check="bool")
    keep_checkpoints: bool = _setting(False, "", "true | false", check="bool")
    paired_blocks: int = _setting(
        0, "blocks", "0, or integer in [2, n_images / batch_size]", check="blocks"
    )
    jackknife_blocks: int = _setting(
        0,
        "blocks",
        "0, or integer in [2, n_images / batch_size] (20 or more for a useful interval)",
        check="blocks",
    )
    #: Given images only (``images.auc_interval``): the interval of the test AUC.
    auc_interval: str = field(default="delong", metadata={"config": "images.auc_interval"})

    def __post_init__(self) -> None:
        for item in dataclasses.fields(self):
            check = item.metadata.get("check")
            if check is not None:
                CHECKS[check](self, item.name, getattr(self, item.name))

    @classmethod
    def from_config(cls, cfg) -> RunSettings:
        """The settings of a composed run configuration, checked (one
        :class:`~torchstereo.errors.ConfigError` line for the first bad value). A key the
        configuration does not hold keeps its default; one it holds as null is checked as
        null (``max_memory_gb: null`` is the default budget, a null count is 0)."""
        values: dict[str, Any] = {}
        for item in dataclasses.fields(cls):
            node, present = cfg, True
            for part in item.metadata.get("config", item.name).split("."):
                if node is None or not hasattr(node, "get") or part not in node:
                    present = False
                    break
                node = node.get(part)
            if not present:
                continue  # absent from this configuration: the default
            if node is None and item.metadata.get("check") in ("count>=0", "blocks"):
                node = 0  # (a count left empty is none)
            if node is None and item.metadata.get("check") == "report_at":
                node = ()
            if item.name == "report_at":
                node = (
                    tuple(node)
                    if hasattr(node, "__iter__") and not isinstance(node, str)
                    else (node,)
                )
            values[item.name] = node
        return cls(**values)

    def replace(self, **changes) -> RunSettings:
        return dataclasses.replace(self, **changes)

    def get(self, name: str, default: Any = None) -> Any:
        """``getattr`` with a default, as the configuration's ``get`` reads."""
        return getattr(self, name, default)


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _count(minimum: int):
    def check(settings: RunSettings, name: str, value: Any) -> None:
        if not _whole(value) or value < minimum:
            raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")

    return check


def _images(settings: RunSettings, name: str, value: Any) -> None:
    """``n_images``: a count ≥ 2, or null (a finite source's every image, resolved when the
    source is built: torchstereo.engine.grid.build_points)."""
    if value is not None:
        _count(2)(settings, name, value)


def _seed(settings: RunSettings, name: str, value: Any) -> None:
    if not _whole(value) or not 0 <= value < 2**64:
        raise ConfigError(f"seed must be an integer in [0, 2**64), got {value!r}")


def _switch(settings: RunSettings, name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name} must be true or false, got {value!r}")


def _gigabytes(settings: RunSettings, name: str, value: Any) -> None:
    if value is None and name == "max_memory_gb":
        return  # the default budget (torchstereo.resources.default_budget)
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or not (math.isfinite(float(value)) and float(value) > 0):
        raise ConfigError(f"{name} must be a positive number of GB, got {value!r}")


def _report_at(settings: RunSettings, name: str, value: Any) -> None:
    entries = value if isinstance(value, tuple) else (value,)
    for count in entries:
        most = math.inf if settings.n_images is None else settings.n_images
        if not _whole(count) or not 2 <= count <= most:
            raise ConfigError(f"report_at entries must be integers in [2, n_images], got {count!r}")


def _blocks(settings: RunSettings, name: str, value: Any) -> None:
    """0, or 2 up to one block per batch."""
    if settings.n_images is None:
        return  # checked again once the source has said how many images it holds
    most = settings.n_images // settings.batch_size
    if value != 0 and not (_whole(value) and 2 <= value <= most):
        advice = " (20 or more for a useful interval)" if name == "jackknife_blocks" else ""
        raise ConfigError(
            f"{name} must be 0 or an integer in [2, n_images / batch_size = {most}]{advice}, "
            f"got {value!r}"
        )


#: The checks a field names in its metadata; each raises one ConfigError line.
CHECKS = {
    "count>=0": _count(0), "count>=1": _count(1), "images": _images, "seed": _seed,
    "bool": _switch, "gb": _gigabytes, "gb_or_null": _gigabytes, "report_at": _report_at,
    "blocks": _blocks,
}  # fmt: skip


def setting_docs() -> dict[str, tuple[str | None, str, str]]:
    """``{key: (meaning or None, unit, allowed values)}`` of every setting that is a key of
    ``conf/config.yaml`` (the configuration reference, torchstereo.docs)."""
    return {
        item.name: (item.metadata["doc"], item.metadata["unit"], item.metadata["allowed"])
        for item in dataclasses.fields(RunSettings)
        if "unit" in item.metadata
    }

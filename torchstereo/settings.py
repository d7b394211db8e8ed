"""The run's own settings, typed: how many images, in which batches, checkpointed how often.

The stages (volumes, S, T, readout, estimator) are built from their config nodes; what is left
of a configuration is the run's settings, read once into a :class:`RunSettings` by the runner
(:meth:`RunSettings.from_config`) and passed down: the streaming loop, the passes over it and
the outputs take these fields, never the raw configuration. Each field declares its unit, its
allowed values and its meaning once (``field(metadata=…)``), and the configuration reference
(``python -m torchstereo.docs``, docs/config.md and ``--help``) reads them from here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

__all__ = ["RunSettings", "setting_docs"]


def _setting(default: Any, unit: str, allowed: str, doc: str | None = None, **kw) -> Any:
    """A field with its unit, allowed values and meaning (``None``: the YAML's own comment)."""
    metadata = {"unit": unit, "allowed": allowed, "doc": doc}
    if isinstance(default, list | tuple):
        return field(default_factory=lambda: tuple(default), metadata=metadata, **kw)
    return field(default=default, metadata=metadata, **kw)


@dataclass(frozen=True)
class RunSettings:
    """The run-level keys of ``conf/config.yaml`` (their checks: torchstereo.engine.checks)."""

    n_images: int = _setting(
        30000, "images per class", "integer ≥ 2 (and enough for the rank: p + 4)"
    )
    seed: int = _setting(0, "", "integer ≥ 0")
    batch_size: int = _setting(500, "volumes", "integer ≥ 1")
    max_covariance_gb: float = _setting(2.0, "GB (10⁹ bytes)", "number > 0")
    max_memory_gb: float | None = _setting(None, "GB (10⁹ bytes)", "null or number > 0")
    samples_to_save: int = _setting(4, "images per class", "integer ≥ 0")
    log_every: int = _setting(10000, "images per class", "integer ≥ 0 (0: no running points)")
    report_at: tuple[int, ...] = _setting(
        (), "images per class", "list of integers in [2, n_images]"
    )
    checkpoint_every: int = _setting(10, "batches", "integer ≥ 1")
    tensorboard: bool = _setting(
        True, "", "true | false", "write TensorBoard events in <run dir>/tensorboard"
    )
    progress: bool = _setting(
        True, "", "true | false", "show a progress bar of the images streamed"
    )
    resume: bool = _setting(True, "", "true | false")
    force: bool = _setting(False, "", "true | false")
    keep_checkpoints: bool = _setting(False, "", "true | false")
    paired_blocks: int = _setting(0, "blocks", "0, or integer in [2, n_images / batch_size]")
    jackknife_blocks: int = _setting(
        0,
        "blocks",
        "0, or integer in [2, n_images / batch_size] (20 or more for a useful interval)",
    )
    #: Given images only (``images.auc_interval``): the interval of the test AUC.
    auc_interval: str = field(default="delong", metadata={"config": "images.auc_interval"})

    @classmethod
    def from_config(cls, cfg) -> RunSettings:
        """The settings of a composed (and checked) run configuration."""
        values: dict[str, Any] = {}
        for item in dataclasses.fields(cls):
            key = item.metadata.get("config", item.name)
            node, value = cfg, None
            for part in key.split("."):
                node = node.get(part) if node is not None and hasattr(node, "get") else None
            value = node
            if value is None and item.name not in ("max_memory_gb",):
                continue  # absent from this configuration: the default
            if item.name == "report_at":
                value = tuple(int(v) for v in value)
            values[item.name] = value
        return cls(**values)

    def replace(self, **changes) -> RunSettings:
        return dataclasses.replace(self, **changes)

    def get(self, name: str, default: Any = None) -> Any:
        """``getattr`` with a default, as the configuration's ``get`` reads."""
        return getattr(self, name, default)


def setting_docs() -> dict[str, tuple[str | None, str, str]]:
    """``{key: (meaning or None, unit, allowed values)}`` of every setting that is a key of
    ``conf/config.yaml`` (the configuration reference, torchstereo.docs)."""
    return {
        item.name: (item.metadata["doc"], item.metadata["unit"], item.metadata["allowed"])
        for item in dataclasses.fields(RunSettings)
        if "unit" in item.metadata
    }

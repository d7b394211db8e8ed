"""A point of a run: its settings, its Observer and estimator, its results folder, its moments.

The engine's modules share these two pieces; they live apart from the grid that builds the
points (:mod:`torchstereo.engine.grid`), so that nothing the grid imports imports it back.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from torchstereo.config import EstimatorSpec
from torchstereo.observer import Observer
from torchstereo.settings import RunSettings

__all__ = ["GridPoint", "Moments", "stream_sizes"]


@dataclass
class GridPoint:
    """One point of a run: its settings, Observer and estimator, its stereo angle and its results
    folder.

    ``cfg`` is the point's configuration where a run folder records it (its fingerprint, the
    stored config, the log labels and the TensorBoard hyperparameters); a point built in memory
    from typed stages (``observe()``) has none, and nothing below the sinks reads it.
    """

    name: str
    cfg: DictConfig | None
    observer: Observer
    estimator: EstimatorSpec
    out: Path | None
    settings: RunSettings
    #: The stereo angle β of the point's renderer, degrees (0 for given views).
    beta: float = 0.0

    @property
    def fingerprint(self) -> str:
        """What decides this point's numbers: its config and the data its background reads
        (``""`` for a point without a config: nothing stores or resumes it)."""
        from torchstereo.engine.outputs import fingerprint

        if self.cfg is None:
            return ""
        return fingerprint(self.cfg, self.observer.content_fingerprint)

    @property
    def absent_key(self) -> str:
        """Signal-absent moments depend on S only: shared by every amplitude of one β."""
        return f"absent/beta={self.beta:g}"

    @property
    def present_key(self) -> str:
        return f"present/{self.name or 'run'}"


@dataclass
class Moments:
    """The training moments of both classes and the readout sample of each (``None`` where
    none was kept)."""

    absent: Any
    present: Any
    absent_sample: torch.Tensor | None = None
    present_sample: torch.Tensor | None = None

    @property
    def samples(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        return self.absent_sample, self.present_sample


def stream_sizes(points: list[GridPoint]) -> dict[str, int]:
    """Length of the vectors of each accumulated class stream of the run."""
    sizes = {}
    for point in points:
        sizes.setdefault(point.absent_key, point.observer.p_accumulated)
        if "present" in point.estimator.classes:
            sizes[point.present_key] = point.observer.p_accumulated
    return sizes

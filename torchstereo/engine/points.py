"""A point of a run: its config, its Observer and estimator, its results folder, its moments.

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

__all__ = ["GridPoint", "Moments", "stream_sizes"]


@dataclass
class GridPoint:
    """One point of a run: its own config, Observer and estimator, and its results folder."""

    name: str
    cfg: DictConfig
    observer: Observer
    estimator: EstimatorSpec
    out: Path

    @property
    def fingerprint(self) -> str:
        """What decides this point's numbers: its config and the data its background reads."""
        from torchstereo.engine.outputs import fingerprint

        return fingerprint(self.cfg, self.observer.content_fingerprint)

    @property
    def beta(self) -> float:
        return float(self.cfg.render.get("beta", 0.0))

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

"""Run checkpoints: everything needed to continue an interrupted run exactly.

A checkpoint holds the accumulator states (float64 moments), the number of batches each rank has
finished and a fingerprint of the configuration that produced them. It is written with
:func:`torchstereo.io._atomic.atomic_path`, so a kill during the write leaves the previous
checkpoint intact; a checkpoint whose fingerprint differs from the current run is never loaded.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from torchstereo.io._atomic import atomic_path

CHECKPOINT_VERSION = 1


def checkpoint_path(run_dir: str | os.PathLike, rank: int, tag: str = "") -> Path:
    """Path of rank ``rank``'s checkpoint inside ``run_dir`` (``tag`` names a separate pass,
    such as template training)."""
    return Path(run_dir) / "checkpoints" / f"{tag}rank{rank}.pt"


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any], *, fingerprint: str) -> None:
    """Write ``state`` atomically, tagged with the run's configuration ``fingerprint``."""
    payload = {"version": CHECKPOINT_VERSION, "fingerprint": fingerprint, "state": state}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | os.PathLike, *, fingerprint: str) -> dict[str, Any] | None:
    """The saved state, or ``None`` when there is none or it belongs to another configuration."""
    path = Path(path)
    if not path.is_file():
        return None
    payload = torch.load(path, map_location="cpu", weights_only=False)
    if payload.get("version") != CHECKPOINT_VERSION or payload.get("fingerprint") != fingerprint:
        return None
    return payload["state"]

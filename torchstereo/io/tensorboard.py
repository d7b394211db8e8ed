"""Rank-zero TensorBoard logging of a run: running SNR, throughput, images, K′, hparams."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch


def _unit_range(image: torch.Tensor) -> torch.Tensor:
    """Scale an image to [0, 1] for display (min–max; a constant image maps to 0.5)."""
    image = image.detach().float().cpu()
    low, high = image.min(), image.max()
    if not torch.isfinite(low) or not torch.isfinite(high) or high <= low:
        return torch.full_like(image, 0.5)
    return (image - low) / (high - low)


def flat_hparams(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested configuration as TensorBoard hparams: one dotted key per leaf
    (``render.beta``), a node's ``_target_`` under the node's own name (``background`` →
    ``WhiteNoise``), the items of a list of nodes by index (``display.ops.0``), other lists
    and ``None`` as their text."""
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            target = value.get("_target_")
            if target is not None:
                flat[name] = str(target).rsplit(".", 1)[-1]
            rest = {k: v for k, v in value.items() if k != "_target_"}
            flat.update(flat_hparams(rest, f"{name}."))
        elif isinstance(value, list) and any(isinstance(v, Mapping) for v in value):
            flat.update(flat_hparams({str(i): v for i, v in enumerate(value)}, f"{name}."))
        elif isinstance(value, bool | int | float | str):
            flat[name] = value
        else:
            flat[name] = str(value)
    return flat


class RunLogger:
    """TensorBoard events for one observer run, written by rank zero only.

    Every method is a no-op when ``enabled`` is false (other ranks, or ``tensorboard: false``).
    Use as a context manager so the event file is flushed and closed even when a run fails.
    """

    def __init__(self, log_dir: str | os.PathLike, *, enabled: bool = True) -> None:
        self.writer = None
        if enabled:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(log_dir))

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
            self.writer = None

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        if self.writer is None:
            return
        for name, value in values.items():
            if value is not None:
                self.writer.add_scalar(name, float(value), global_step=step)

    def snr(self, result: Any, step: int) -> None:
        """The running SNR and its interval, at ``step`` = images per class so far, and
        ``snr/auc_from_snr`` = Φ(SNR/√2) (the empirical ``auc`` of test images is logged once,
        as ``decision/auc``, by :func:`torchstereo.engine.outputs.log_tensorboard`)."""
        self.scalars(
            {
                "snr/snr": result.snr,
                "snr/ci_low": result.ci_low,
                "snr/ci_high": result.ci_high,
                "snr/ci_exact_low": result.ci_exact_low,
                "snr/ci_exact_high": result.ci_exact_high,
                "snr/se_ratio": result.se_ratio,
                "snr/snr_biased": result.snr_biased,
                "snr/rank": result.rank,
                "snr/auc_from_snr": result.auc,  # Φ(SNR/√2): the estimator's auc field
            },
            step,
        )

    def views(self, tag: str, views: torch.Tensor, step: int = 0) -> None:
        """Log each view of one rendered sample ``(views, H, W)`` as a grayscale image."""
        if self.writer is None:
            return
        names = {1: ["image"], 2: ["left", "right"]}.get(
            len(views), [f"view{index}" for index in range(len(views))]
        )
        for name, view in zip(names, views):
            self.writer.add_image(f"{tag}/{name}", _unit_range(view)[None], global_step=step)

    def heatmap(self, tag: str, image: torch.Tensor, step: int = 0) -> None:
        """Log a 2D map (signal estimate, K′) through a colour map, min–max scaled."""
        if self.writer is None:
            return
        from matplotlib import colormaps

        scaled = _unit_range(image).numpy()
        rgb = colormaps["viridis"](scaled)[..., :3]
        self.writer.add_image(tag, torch.from_numpy(rgb).permute(2, 0, 1), global_step=step)

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """Record the run's parameters with its final metrics so sweeps compare side by side."""
        if self.writer is None:
            return
        clean = {
            key: (value if isinstance(value, (int, float, str, bool)) else str(value))
            for key, value in hparams.items()
        }
        self.writer.add_hparams(clean, {k: float(v) for k, v in metrics.items()}, run_name=".")

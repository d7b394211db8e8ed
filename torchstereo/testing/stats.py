"""Slow, obviously correct references of the statistics, for tests."""

from __future__ import annotations

import torch
from torch import Tensor

from torchstereo.stats.kprime import _check


def kprime_reference(covariance, width: int, height: int) -> Tensor:
    """Loop-over-offsets reference for :func:`kprime` (slow; for tests on small images)."""
    covariance = _check(covariance, width, height)
    k4 = covariance.reshape(height, width, height, width)
    out = torch.zeros(2 * height - 1, 2 * width - 1, dtype=torch.float64)
    for dy in range(-(height - 1), height):
        for dx in range(-(width - 1), width):
            total, count = 0.0, 0
            for y in range(height):
                for x in range(width):
                    if 0 <= y + dy < height and 0 <= x + dx < width:
                        total += float(k4[y, x, y + dy, x + dx])
                        count += 1
            out[dy + height - 1, dx + width - 1] = total / count
    return out

"""Slow, obviously correct references of the backgrounds, for tests."""

from __future__ import annotations

import math

import torch

from torchstereo.volumes._grid import voxel_centres


def lumps_reference(
    centres: torch.Tensor, shape: tuple[int, int, int], *, variance: float, amplitude: float
) -> torch.Tensor:
    """Slow, obviously-correct lump sum: ``b(r) = Σⱼ a·exp(-|r - cⱼ|²/(2σ²))`` in float64.

    Args:
        centres: lump centres ``(J, 3)`` in ``(z, y, x)`` world coordinates.
        shape: ``(D, H, W)``.

    Returns:
        float64 ``(D, H, W)``: every lump evaluated at every voxel centre, no truncation.
    """
    grid = voxel_centres(torch.arange(math.prod(shape)), tuple(shape))  # (D·H·W, 3)
    total = torch.zeros(grid.shape[0], dtype=torch.float64)
    for chunk in centres.to(torch.float64).split(256):
        distance2 = ((grid[:, None, :] - chunk[None, :, :]) ** 2).sum(-1)
        total += torch.exp(-distance2 / (2 * variance)).sum(-1)
    return (amplitude * total).reshape(shape)

"""Helpers shared by the background tests: flat voxel indices and empirical covariances."""

from __future__ import annotations

import math

import numpy as np
import torch


def flat(shape, k, j, i):
    """Flat index of voxel (z=k, y=j, x=i) in a raveled ``(D, H, W)`` volume."""
    return (k * shape[1] + j) * shape[2] + i


def empirical_cov(x: torch.Tensor, pairs):
    """Sample covariance of columns (u, v) of ``x`` (N, p) and its standard error from the data."""
    x = x.double()
    xc = x - x.mean(0)
    n = x.shape[0]
    est, se = [], []
    for u, v in pairs:
        prod = xc[:, u] * xc[:, v]
        est.append(float(prod.sum()) / (n - 1))
        se.append(float(prod.std()) / math.sqrt(n))
    return np.array(est), np.array(se)

"""Shared timing helpers for the benchmarks: medians over repeats and in-process baselines."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch


def median_seconds(fn: Callable[[], object], *, repeats: int = 5, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def randn_rate(numel: int = 32**3, batch: int = 256, *, repeats: int = 5) -> float:
    """Raw ``torch.randn`` rate in volumes of ``numel`` float32 values per second."""
    out = torch.empty(batch, numel)
    seconds = median_seconds(lambda: torch.randn(batch, numel, out=out), repeats=repeats)
    return batch / seconds


def gemm_flops(n: int = 2048, k: int = 4096, *, dtype=torch.float64, repeats: int = 5) -> float:
    """Dense GEMM rate (FLOP/s) of ``(n × k) @ (k × n)`` in ``dtype``."""
    a = torch.randn(n, k, dtype=dtype)
    b = torch.randn(k, n, dtype=dtype)
    out = torch.empty(n, n, dtype=dtype)
    seconds = median_seconds(lambda: torch.mm(a, b, out=out), repeats=repeats)
    return 2.0 * n * n * k / seconds


def header(title: str) -> None:
    print(f"== {title} (torch {torch.__version__}, {torch.get_num_threads()} threads) ==")

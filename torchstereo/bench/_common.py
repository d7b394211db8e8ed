"""Shared helpers of the benchmarks: medians over repeats, in-process baselines, formatting."""

from __future__ import annotations

import math
import re
import statistics
import time
from collections.abc import Callable, Sequence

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


def timed_call(fn: Callable[[], object], min_seconds: float) -> float:
    """Mean wall seconds per call of ``fn()``, calling it until ``min_seconds`` have passed (at
    least once): a fast renderer is then timed over as long a window as a slow one, so that a
    burst of load on a shared machine does not decide its rate."""
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return elapsed / calls


def interleaved_medians(
    fns: Sequence[Callable[[], object]], *, repeats: int, min_seconds: float
) -> list[float]:
    """Median over ``repeats`` rounds of each ``fn``'s :func:`timed_call`, every round timing
    all of ``fns`` in turn: a change of load hits all of them alike."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times, strict=True):
            ts.append(timed_call(fn, min_seconds))
    return [statistics.median(ts) for ts in times]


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


def fmt(x: float | None, spec: str = ".3g") -> str:
    """``x`` formatted with ``spec``; a dash for a missing value (None or NaN)."""
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def markdown(columns: list[str], rows: list[list[str]]) -> str:
    """A Markdown table of ``rows`` (lists of cells) under ``columns``."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def plain(doc: str) -> str:
    """A docstring as plain text for ``--help``, without its reStructuredText markup: a role
    such as :class:`~torchstereo.render.Rig` reads Rig, a literal reads as its text."""
    doc = re.sub(r":[a-z]+:`~(?:\w+\.)*(\w+)`", r"\1", doc)
    doc = re.sub(r":[a-z]+:`([^`]+)`", r"\1", doc)
    return re.sub(r"``([^`]+)``", r"\1", doc)

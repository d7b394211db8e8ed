"""Seeded Monte Carlo from the exact Gaussian model: unbiasedness and interval coverage.

Each trial draws m signal-absent and n signal-present float32 images N(μ, K), N(μ + Δ, K)
(μ = 128, a fixed correlated K, small p) and runs the three estimators on fresh accumulators.
Unbiasedness: the mean over trials is within 3 standard errors (from the trial spread) of the
truth. Coverage: the fraction of 95% intervals containing the true SNR is within 4 binomial
standard errors of 0.95: [0.93, 0.97] for the 2,000 trials of the default suite, ±0.006 for the
20,000 trials per configuration of the slow test.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchstereo.stats import CovarianceAccumulator, snr_known_difference, snr_unknown_means

LEVEL = 0.95


def _model(p: int, snr: float):
    g = torch.Generator().manual_seed(2014)
    a = torch.randn(p, p, generator=g, dtype=torch.float64)
    k = a @ a.T / p + 0.3 * torch.eye(p, dtype=torch.float64)
    d = torch.randn(p, generator=g, dtype=torch.float64)
    d *= snr / math.sqrt(float(d @ torch.linalg.solve(k, d)))
    return torch.linalg.cholesky(k), d


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny matrices: threading only adds wake-up latency (large on a busy machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _run(p: int, m: int, n: int, snr: float, trials: int, seed: int) -> dict[str, torch.Tensor]:
    chol, delta = _model(p, snr)
    mu = torch.full((p,), 128.0, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    rows: dict[str, list[list[float]]] = {"absent_only": [], "pooled": [], "unknown_means": []}
    for _ in range(trials):
        x1 = mu + torch.randn(m, p, generator=g, dtype=torch.float64) @ chol.T
        x2 = mu + delta + torch.randn(n, p, generator=g, dtype=torch.float64) @ chol.T
        absent = CovarianceAccumulator(p).update(x1.float())
        present = CovarianceAccumulator(p).update(x2.float())
        results = {
            "absent_only": snr_known_difference(delta, absent, level=LEVEL),
            "pooled": snr_known_difference(delta, absent, present, level=LEVEL),
            "unknown_means": snr_unknown_means(absent, present, level=LEVEL),
        }
        for name, r in results.items():
            assert r.rank == p
            rows[name].append([r.snr, r.snr2_unbiased, r.snr_biased, r.ci_low, r.ci_high])
    return {name: torch.tensor(v, dtype=torch.float64) for name, v in rows.items()}


def _within(values: torch.Tensor, truth: float, n_se: float = 3.0) -> tuple[bool, str]:
    mean, se = float(values.mean()), float(values.std() / math.sqrt(values.numel()))
    return abs(mean - truth) <= n_se * se, f"mean {mean:.5f} vs {truth:.5f} (SE {se:.5f})"


def _check(table: dict[str, torch.Tensor], truth: float, trials: int) -> None:
    half_band = 4.0 * math.sqrt(LEVEL * (1 - LEVEL) / trials)
    for name, v in table.items():
        snr, snr2, biased, low, high = v.unbind(1)
        ok, msg = _within(snr2, truth**2)
        assert ok, f"{name}: SNR² estimate biased: {msg}"
        if name != "unknown_means":  # γ·sqrt(T) is unbiased for the SNR itself
            ok, msg = _within(snr, truth)
            assert ok, f"{name}: SNR estimate biased: {msg}"
        # the test has power: sqrt(T) (Eq. 4 on the estimate) is clearly biased upwards
        se = float(biased.std()) / math.sqrt(trials)
        assert float(biased.mean()) - truth > 3 * se, f"{name}: sqrt(T) unexpectedly unbiased"
        coverage = float(((low <= truth) & (truth <= high)).double().mean())
        assert abs(coverage - LEVEL) <= half_band, f"{name}: coverage {coverage:.4f}"
        assert bool((low <= high).all())


def test_estimators_unbiased_and_intervals_cover_2000_trials():
    trials = 2000  # coverage band [0.93, 0.97]
    _check(_run(6, 30, 30, 1.5, trials, seed=1), 1.5, trials)


@pytest.mark.slow
@pytest.mark.parametrize("p,m,n,snr", [(6, 30, 30, 1.5), (10, 25, 40, 0.8), (4, 200, 120, 2.5)])
def test_estimators_unbiased_and_intervals_cover_20000_trials(p, m, n, snr):
    trials = 20_000  # coverage band 0.95 ± 0.0062
    _check(_run(p, m, n, snr, trials, seed=p + m + n), snr, trials)

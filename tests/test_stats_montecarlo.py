"""Seeded Monte Carlo from the exact Gaussian model: unbiasedness and interval coverage.

Each trial draws m signal-absent and n signal-present float32 images N(μ, K), N(μ + Δ, K)
(μ = 128, a fixed correlated K, small p) and runs the three estimators on fresh accumulators.
Unbiasedness: the mean over trials is within 3 standard errors (from the trial spread) of the
truth. Coverage: the fraction of 95% intervals containing the true SNR is within 4 binomial
standard errors of 0.95: [0.93, 0.97] for the 2,000 trials of the default suite, ±0.006 for the
20,000 trials per configuration of the slow test.

The structural cases (docs/design.md, Statistics) run in the fast suite too: identical β = 0
views and linearly dependent pixels (structural rank below p), and N = p + 4 … p + 10 images,
where a truncated rank would bias every estimate. A mean is tested only where the estimate has
a finite fourth moment, so that its standard error from the trials is itself reliable: for the
noncentral F of unknown means this needs N − r − 1 > 8, for γ·sqrt(T) of a known Δ
k − r + 1 > 4, for its SNR² k − r + 1 > 8.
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


# --- structural rank and few images --------------------------------------------------------------
def _simulate(
    chol: torch.Tensor, delta: torch.Tensor, m: int, n: int, trials: int, seed: int, *,
    expand=None, rank: int, estimators=("absent_only", "pooled", "unknown_means"),
) -> dict[str, torch.Tensor]:  # fmt: skip
    """Trials of N(0, K), N(Δ, K) float64 images (``expand`` maps them to the observed vector)."""
    g = torch.Generator().manual_seed(seed)
    p = chol.shape[0]
    full = delta if expand is None else expand(delta[None])[0]
    rows: dict[str, list[list[float]]] = {name: [] for name in estimators}
    noise = torch.randn(trials, m + n, p, generator=g, dtype=torch.float64) @ chol.T
    for trial in range(trials):
        x1, x2 = noise[trial, :m], noise[trial, m:] + delta
        if expand is not None:
            x1, x2 = expand(x1), expand(x2)
        absent = CovarianceAccumulator(x1.shape[1]).update(x1)
        present = CovarianceAccumulator(x1.shape[1]).update(x2)
        for name in estimators:
            if name == "absent_only":
                r = snr_known_difference(full, absent, level=LEVEL)
            elif name == "pooled":
                r = snr_known_difference(full, absent, present, level=LEVEL)
            else:
                r = snr_unknown_means(absent, present, level=LEVEL)
            assert r.rank == r.rank_structural == rank and not r.snr_infinite
            rows[name].append([r.snr, r.snr2_unbiased, r.snr_biased, r.ci_low, r.ci_high])
    return {name: torch.tensor(v, dtype=torch.float64) for name, v in rows.items()}


def _check_where_finite(
    table, truth: float, trials: int, nu: dict[str, int], n_se: float = 3.0
) -> None:
    """Coverage always; the means where the fourth moment is finite (module docstring).

    ``nu``: the denominator degrees of freedom of each estimator's pivot (N − r − 1 for
    unknown means, k − r + 1 for a known Δ); ``n_se``: the band of the means in standard errors.
    """
    half_band = 4.0 * math.sqrt(LEVEL * (1 - LEVEL) / trials)
    for name, v in table.items():
        snr, snr2, biased, low, high = v.unbind(1)
        coverage = float(((low <= truth) & (truth <= high)).double().mean())
        assert abs(coverage - LEVEL) <= half_band, f"{name}: coverage {coverage:.4f}"
        assert bool((low <= high).all())
        if nu[name] > 8:
            ok, msg = _within(snr2, truth**2, n_se)
            assert ok, f"{name}: SNR² estimate biased: {msg}"
            se = float(biased.std()) / math.sqrt(trials)
            assert float(biased.mean()) - truth > 3 * se, f"{name}: sqrt(T) unexpectedly unbiased"
        if name != "unknown_means" and nu[name] > 4:
            ok, msg = _within(snr, truth, n_se)
            assert ok, f"{name}: SNR estimate biased: {msg}"


def test_identical_views_structural_rank_half_of_p():
    # β = 0: L = [x; x], K_L = [[K, K], [K, K]] of rank p_view; truth = one view's SNR
    trials, p, m, n, snr = 3000, 5, 24, 24, 1.5
    chol, delta = _model(p, snr)
    table = _simulate(
        chol, delta, m, n, trials, seed=21, expand=lambda x: torch.cat([x, x], 1), rank=p
    )
    nu = {"absent_only": m - 1 - p + 1, "pooled": m + n - p, "unknown_means": m + n - p - 1}
    _check_where_finite(table, snr, trials, nu)


def test_linearly_dependent_pixels():
    # two pixels are combinations of five others: p = 7, structural rank 5
    trials, p, m, n, snr = 3000, 5, 24, 24, 1.2
    chol, delta = _model(p, snr)
    mix = torch.tensor([[1.0, 1.0, 0, 0, 0], [0, 0, 0.5, -2.0, 1.0]], dtype=torch.float64)
    table = _simulate(
        chol, delta, m, n, trials, seed=22, expand=lambda x: torch.cat([x, x @ mix.T], 1), rank=p
    )
    nu = {"absent_only": m - 1 - p + 1, "pooled": m + n - p, "unknown_means": m + n - p - 1}
    _check_where_finite(table, snr, trials, nu)


@pytest.mark.parametrize("extra", [4, 6, 10])
def test_few_images_n_equals_p_plus_4_to_10(extra):
    # N = p + extra at p = 64, SNR² = 2.25: unknown means (needs p + 4) and the pooled known Δ
    # (needs p + 2); the signal-absent images alone (m − 1 < p) cannot estimate K here. The
    # smallest sample eigenvalues at N = p + 4 often fall below a cut at 1e-4·λmax.
    # The means have heavy tails this close to p: a band of 4 standard errors.
    trials, p, snr = 2000, 64, 1.5
    total = p + extra
    m, n = total // 2, total - total // 2
    chol, delta = _model(p, snr)
    table = _simulate(
        chol, delta, m, n, trials, seed=30 + extra, rank=p, estimators=("pooled", "unknown_means")
    )
    nu = {"pooled": total - p, "unknown_means": total - p - 1}
    _check_where_finite(table, snr, trials, nu, n_se=4.0)

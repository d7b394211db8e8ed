"""The interval for non-Gaussian images (torchstereo.stats.influence, docs/design.md Statistics 6).

The influence-function variance is checked against a simulation of the exact distribution of
T̂ with analytic cumulants; the rescaled interval against the Gaussian one and against a replicate
study of lumpy MIP views; and the rank decision and Δ̂ against rescaled and offset pixels.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchstereo.stats import (
    CovarianceAccumulator,
    snr_known_difference,
    snr_theoretical,
    snr_unknown_means,
    with_interval,
)
from torchstereo.stats.influence import (
    DecisionMoments,
    decision_moments,
    gaussian_influence_variance,
    influence_variance,
    scaled_interval,
)

GAMMA_SHAPE = 2.0  # standardised Gamma(2) noise: skewness 2/√2, excess kurtosis 3


def _gamma_noise(rng, shape):
    return (rng.gamma(GAMMA_SHAPE, size=shape) - GAMMA_SHAPE) / math.sqrt(GAMMA_SHAPE)


def _moments_of(a: np.ndarray) -> DecisionMoments:
    """Analytic moments of u = aᵀe for iid standardised Gamma components e."""
    variance = float(a @ a)
    third = float((a**3).sum()) * 2 / math.sqrt(GAMMA_SHAPE)
    fourth_cumulant = float((a**4).sum()) * 6 / GAMMA_SHAPE
    return DecisionMoments(variance, third / variance**1.5, fourth_cumulant / variance**2, 0)


def _t_statistics(absent, present, *, estimator):
    """T̂ of every replicate ``(R, n, p)``: the estimators' formulas written out in numpy."""
    m, n = absent.shape[1], present.shape[1]
    mean_a, mean_b = absent.mean(1), present.mean(1)
    ca, cb = absent - mean_a[:, None], present - mean_b[:, None]
    scatter_a = np.einsum("rni,rnj->rij", ca, ca)
    scatter_b = np.einsum("rni,rnj->rij", cb, cb)
    if estimator == "unknown_means":
        delta = mean_b - mean_a
        covariance = (scatter_a + scatter_b) / (m + n - 2)
    else:
        delta = np.broadcast_to(KNOWN_DELTA, mean_a.shape)
        covariance = scatter_a / (m - 1)
    return np.einsum("ri,ri->r", delta, np.linalg.solve(covariance, delta[..., None])[..., 0])


KNOWN_DELTA = np.array([2.0, -1.0, 1.5])
MIX_ABSENT = np.array([[1.0, 0.2, 0.0], [0.0, 0.8, 0.3], [0.1, 0.0, 1.2]])
MIX_PRESENT = np.array([[1.4, 0.0, 0.2], [0.3, 1.1, 0.0], [0.0, 0.2, 0.7]])


@pytest.mark.parametrize("estimator", ["unknown_means", "known_difference"])
def test_influence_variance_matches_simulated_spread_of_t(estimator):
    """Skewed, heteroscedastic classes: the SD of T̂ over 1,500 replicates against the formula
    from the analytic moments (first order; p/N = 0.002 leaves well under 1% of higher order)."""
    rng = np.random.default_rng(3)
    replicates, m, n = 1500, 1500, 1500
    mix_present = MIX_PRESENT if estimator == "unknown_means" else MIX_ABSENT
    absent = _gamma_noise(rng, (replicates, m, 3)) @ MIX_ABSENT.T
    present = KNOWN_DELTA + _gamma_noise(rng, (replicates, n, 3)) @ mix_present.T
    t = _t_statistics(absent, present, estimator=estimator)
    cov_a, cov_b = MIX_ABSENT @ MIX_ABSENT.T, mix_present @ mix_present.T
    if estimator == "unknown_means":
        pooled = (m * cov_a + n * cov_b) / (m + n)
        w = np.linalg.solve(pooled, KNOWN_DELTA)
        first, second = _moments_of(MIX_ABSENT.T @ w), _moments_of(mix_present.T @ w)
        predicted = influence_variance(first, second, m, n, estimator=estimator)
    else:
        w = np.linalg.solve(cov_a, KNOWN_DELTA)
        first = _moments_of(MIX_ABSENT.T @ w)
        predicted = influence_variance(first, None, m, n, estimator=estimator)
    gaussian = gaussian_influence_variance(
        float(KNOWN_DELTA @ w), m, n, estimator=estimator, pooled=estimator == "unknown_means"
    )
    ratio = float(t.std(ddof=1)) / math.sqrt(predicted)
    se = 1 / math.sqrt(2 * (replicates - 1))  # of a sample SD (Gaussian-shaped T̂)
    assert abs(ratio - 1) < 4 * se + 0.01
    # and the skewed classes make the Gaussian formula measurably wrong here
    assert abs(math.sqrt(predicted / gaussian) - 1) > 8 * se


def test_gaussian_formulas_in_closed_form():
    t, m, n = 4.0, 300, 200
    total = m + n
    gauss = DecisionMoments(t, 0.0, 0.0, 0)
    um = influence_variance(gauss, gauss, m, n, estimator="unknown_means")
    assert um == pytest.approx(4 * t * total / (m * n) + 2 * t * t / total, rel=1e-14)
    assert um == pytest.approx(
        gaussian_influence_variance(t, m, n, estimator="unknown_means", pooled=True), rel=1e-14
    )
    pooled = influence_variance(gauss, gauss, m, n, estimator="known_difference")
    assert pooled == pytest.approx(2 * t * t / total, rel=1e-14)
    alone = influence_variance(gauss, None, m, n, estimator="known_difference")
    assert alone == pytest.approx(2 * t * t / m, rel=1e-14)
    with pytest.raises(ValueError, match="theoretical"):
        influence_variance(gauss, gauss, m, n, estimator="theoretical")


def test_decision_moments_against_scipy():
    from scipy import stats

    x = _gamma_noise(np.random.default_rng(0), 5000)
    moments = decision_moments(torch.from_numpy(x), 1.0)
    assert moments.skewness == pytest.approx(stats.skew(x), rel=1e-12)
    assert moments.excess_kurtosis == pytest.approx(stats.kurtosis(x), rel=1e-12)
    assert decision_moments(torch.ones(10), 0.0).excess_kurtosis == 0.0
    with pytest.raises(ValueError, match="at least 4"):
        decision_moments(torch.ones(3), 1.0)
    with pytest.raises(ValueError, match="NaN"):
        decision_moments(torch.tensor([1.0, 2.0, float("nan"), 3.0]), 1.0)


def test_scaled_interval_keeps_shape_and_sign():
    assert scaled_interval(2.0, 1.5, 2.7, 1.0) == (1.5, 2.7)
    low, high = scaled_interval(2.0, 1.5, 2.7, 2.0)
    assert (low, high) == pytest.approx((1.0, 3.4))
    assert scaled_interval(0.3, 0.0, 0.9, 3.0) == (0.0, pytest.approx(2.1))  # SNR ≥ 0
    assert scaled_interval(math.inf, math.inf, math.inf, 2.0) == (math.inf, math.inf)


def _accumulators(absent, present):
    a, b = CovarianceAccumulator(absent.shape[1]), CovarianceAccumulator(present.shape[1])
    return a.update(absent), b.update(present)


def test_with_interval_on_gaussian_images_is_the_exact_one_up_to_noise():
    g = torch.Generator().manual_seed(5)
    absent = torch.randn(4000, 6, generator=g, dtype=torch.float64)
    present = torch.randn(4000, 6, generator=g, dtype=torch.float64) + 0.2
    acc_a, acc_b = _accumulators(absent, present)
    exact = snr_unknown_means(acc_a, acc_b)
    r = with_interval(exact, acc_a, acc_b, absent, present)
    assert r.ci_method == "influence" and r.interval_sample == 4000
    assert (r.ci_exact_low, r.ci_exact_high) == (exact.ci_low, exact.ci_high)
    # SE of the sample kurtosis sqrt(24/4000) = 0.08; the ratio moves by at most ~1/4 of it
    assert abs(r.se_ratio - 1) < 4 * 0.25 * math.sqrt(24 / 4000)
    assert abs(r.kurtosis_absent) < 4 * math.sqrt(24 / 4000)
    assert r.snr == exact.snr and r.ci_low < r.snr < r.ci_high
    kept = with_interval(exact, acc_a, acc_b, absent, present, method="exact")
    assert (kept.ci_low, kept.ci_high, kept.ci_method) == (exact.ci_low, exact.ci_high, "exact")
    assert kept.se_ratio == r.se_ratio  # the diagnostics are measured either way


def test_with_interval_widens_for_heavy_tails_and_checks_input():
    rng = np.random.default_rng(8)
    absent = rng.laplace(size=(3000, 4))  # excess kurtosis 3
    present = rng.laplace(size=(3000, 4))
    present[:, 0] += 0.3
    acc_a, acc_b = _accumulators(absent, present)
    exact = snr_known_difference(torch.tensor([0.3, 0.0, 0.0, 0.0]), acc_a)
    r = with_interval(exact, acc_a, None, absent)
    assert math.isnan(r.kurtosis_present) and r.kurtosis_absent > 2
    assert r.se_ratio == pytest.approx(math.sqrt((r.kurtosis_absent + 2) / 2), rel=1e-12)
    assert r.ci_low < exact.ci_low and r.ci_high > exact.ci_high
    assert r.auc_ci_low < exact.auc_ci_low
    with pytest.raises(ValueError, match=r"absent_sample must have shape \(k, 4\)"):
        with_interval(exact, acc_a, None, absent[:, :3])
    with pytest.raises(ValueError, match="method"):
        with_interval(exact, acc_a, None, absent, method="bootstrap")
    theory = snr_theoretical(torch.ones(4), torch.eye(4))
    assert with_interval(theory, acc_a, None, absent) is theory


def test_rescaled_pixels_leave_every_estimator_unchanged():
    """Half of 16 pixels in units 1e-8 as large: same rank and SNR (< 1e-6 relative)."""
    g = torch.Generator().manual_seed(2)
    mix = torch.randn(16, 16, generator=g, dtype=torch.float64) * 0.3 + torch.eye(16)
    absent = torch.randn(3000, 16, generator=g, dtype=torch.float64) @ mix
    present = torch.randn(3000, 16, generator=g, dtype=torch.float64) @ mix + 0.05
    units = torch.ones(16, dtype=torch.float64)
    units[::2] = 1e-8
    delta = torch.full((16,), 0.05, dtype=torch.float64)
    results = []
    for scale in (torch.ones(16, dtype=torch.float64), units):
        acc_a, acc_b = _accumulators(absent * scale, present * scale)
        results.append(
            (
                snr_unknown_means(acc_a, acc_b),
                snr_known_difference(delta * scale, acc_a, acc_b),
                snr_theoretical(delta * scale, mix.T @ mix * torch.outer(scale, scale)),
            )
        )
    for plain, scaled in zip(*results):
        assert scaled.rank == plain.rank == 16
        assert scaled.snr == pytest.approx(plain.snr, rel=1e-6)


def test_common_offset_does_not_round_the_mean_difference():
    """A common offset of 1e12 on float64 data: the same SNR as the data without it."""
    g = torch.Generator().manual_seed(4)
    absent = torch.randn(2000, 8, generator=g, dtype=torch.float64)
    present = torch.randn(2000, 8, generator=g, dtype=torch.float64) + 0.1
    offset = 1e12
    far_a, far_b = absent + offset, present + offset
    # the data as stored: x + 1e12 rounded to the 1.2e-4 grid there; the reference sees
    # exactly those values less the offset (Sterbenz: the subtraction is exact)
    near = _accumulators(far_a - offset, far_b - offset)
    far = _accumulators(far_a, far_b)
    for estimate in (
        lambda a, b: snr_unknown_means(a, b),
        lambda a, b: snr_known_difference(torch.full((8,), 0.1), a, b),
    ):
        assert estimate(*far).snr == pytest.approx(estimate(*near).snr, rel=1e-9)


def test_zero_variance_pixel_keeps_the_infinite_snr():
    """A constant pixel (its variance round-off of its own value) is not rescaled into a
    direction of variance: Δ on it still makes the SNR infinite."""
    g = torch.Generator().manual_seed(6)
    absent = torch.randn(500, 4, generator=g, dtype=torch.float64)
    present = torch.randn(500, 4, generator=g, dtype=torch.float64) + 0.1
    absent[:, 3], present[:, 3] = 0.1, 0.3  # never varies; the classes differ on it
    acc_a, acc_b = _accumulators(absent, present)
    with pytest.warns(UserWarning, match="infinite"):
        r = snr_unknown_means(acc_a, acc_b)
    assert r.snr_infinite and r.rank_structural == 3


def test_lumpy_mip_replicates_fit_the_default_interval_not_the_exact_one():
    """100 seeds of Stereo_V on 16³ lumpy MIP views (β = 30°, a′ = 0.07), 1,000 images per
    class: the default (influence) interval's mean width over 3.92 replicate SDs lies within
    four standard errors of 1 (the SD of 100 replicates is known to about 7%); the exact
    interval's does not (it is about 0.56 here: the spread is 1.8 times what it implies)."""
    from torchstereo import compose
    from torchstereo.observer import Observer

    observer = Observer.from_config(compose(["experiment=stereo_v_lumpy", "size=16"]))
    assert not observer.gaussian_data
    n, seeds = 1000, range(100)
    snrs, widths = [], {"influence": [], "exact": []}
    for seed in seeds:
        absent = observer(range(n), seed=seed, cls="absent")
        present = observer(range(n), seed=seed, cls="present")
        acc_a, acc_b = _accumulators(absent, present)
        r = with_interval(snr_unknown_means(acc_a, acc_b), acc_a, acc_b, absent, present)
        snrs.append(r.snr)
        widths["influence"].append(r.ci_high - r.ci_low)
        widths["exact"].append(r.ci_exact_high - r.ci_exact_low)
    spread = 3.92 * float(np.std(snrs, ddof=1))
    se = 1 / math.sqrt(2 * (len(seeds) - 1))
    fits = {name: abs(np.mean(w) / spread - 1) < 4 * se for name, w in widths.items()}
    assert fits == {"influence": True, "exact": False}


@pytest.mark.slow
def test_lumpy_mip_default_interval_covers_a_known_truth():
    """The larger study at 16³: the truth from 500,000 + 500,000 images of another seed, then 80
    seeds of 4,000 + 4,000: the default interval covers at least 85% (four binomial SEs below
    95%) with a mean width 0.8–1.35 times 3.92 replicate SDs; the exact interval covers less."""
    from torchstereo import compose
    from torchstereo.observer import Observer

    observer = Observer.from_config(compose(["experiment=stereo_v_lumpy", "size=16"]))

    def moments(seed, n, keep=0):
        accs, samples = [], []
        for cls in ("absent", "present"):
            acc = CovarianceAccumulator(observer.p_accumulated)
            for start in range(0, n, 5000):
                x = observer(range(start, min(start + 5000, n)), seed=seed, cls=cls)
                acc.update(x)
                if start == 0:
                    samples.append(x[:keep])
            accs.append(acc)
        return accs, samples

    truth = snr_unknown_means(*moments(998, 500_000)[0]).snr
    rows = []
    for seed in range(7000, 7080):
        (acc_a, acc_b), (sample_a, sample_b) = moments(seed, 4000, keep=4000)
        r = with_interval(snr_unknown_means(acc_a, acc_b), acc_a, acc_b, sample_a, sample_b)
        rows.append((r.snr, r.ci_low, r.ci_high, r.ci_exact_low, r.ci_exact_high))
    snr, low, high, exact_low, exact_high = np.array(rows).T
    covered = np.mean((low <= truth) & (truth <= high))
    exact_covered = np.mean((exact_low <= truth) & (truth <= exact_high))
    width = np.mean(high - low) / (3.92 * np.std(snr, ddof=1))
    assert covered >= 0.95 - 4 * math.sqrt(0.95 * 0.05 / len(rows))
    assert 0.8 <= width <= 1.35
    assert exact_covered < covered - 0.1

"""Paired ΔAUC (DeLong et al. 1988) and the repeated-split interval (Nadeau & Bengio 2003).

The paired DeLong comparison is checked against an independent O(mn) implementation written
here from the definitions (the kernel ψ by broadcasting, the covariance of the structural
components by explicit sums, normal quantiles from the standard library), and its Wald interval
and p-value by simulation of correlated bivariate-normal scores. The repeated-split interval is
checked by simulating whole studies: Gaussian images, a Hotelling (LDA) template trained on part
of each dataset, K random splits, and the true expected test performance of a template trained
on that many images computed from many independent draws.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest
import torch

from torchstereo.stats import delong_difference, delong_pairs, repeated_split_interval

Z = 3.5  # statistical tolerances in binomial standard errors


def psi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The Mann–Whitney kernel ψ(xᵢ, yⱼ) (m, n): 1 if y > x, ½ if tied, 0 otherwise."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return (y[None, :] > x[:, None]) + 0.5 * (y[None, :] == x[:, None])


def reference_delong(xa, ya, xb, yb, level=0.95) -> dict:
    """DeLong, DeLong & Clarke-Pearson (1988) from the definitions, O(mn)."""
    kernels = [psi(xa, ya), psi(xb, yb)]
    m, n = kernels[0].shape
    auc = [k.sum() / (m * n) for k in kernels]
    v10 = [k.sum(axis=0) / m for k in kernels]  # one per present case
    v01 = [k.sum(axis=1) / n for k in kernels]  # one per absent case
    s10, s01 = np.zeros((2, 2)), np.zeros((2, 2))
    for r in range(2):
        for s in range(2):
            s10[r, s] = sum((v10[r][j] - auc[r]) * (v10[s][j] - auc[s]) for j in range(n)) / (n - 1)
            s01[r, s] = sum((v01[r][i] - auc[r]) * (v01[s][i] - auc[s]) for i in range(m)) / (m - 1)
    cov = s10 / n + s01 / m
    contrast = np.array([1.0, -1.0])
    se = math.sqrt(contrast @ cov @ contrast)
    delta = auc[0] - auc[1]
    z = NormalDist().inv_cdf((1 + level) / 2)
    return {
        "delta": delta,
        "se": se,
        "ci_low": delta - z * se,
        "ci_high": delta + z * se,
        "p_value": 2 * NormalDist().cdf(-abs(delta) / se),
        "auc_a": auc[0],
        "auc_b": auc[1],
        "se_a": math.sqrt(cov[0, 0]),
        "se_b": math.sqrt(cov[1, 1]),
        "correlation": cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]),
    }


def correlated_scores(rng, m, n, mu_a, mu_b, rho):
    """Bivariate-normal scores (a, b) per case, correlation rho, present shifted by mu."""
    cov = [[1.0, rho], [rho, 1.0]]
    absent = rng.multivariate_normal([0.0, 0.0], cov, size=m)
    present = rng.multivariate_normal([mu_a, mu_b], cov, size=n)
    return absent[:, 0], present[:, 0], absent[:, 1], present[:, 1]


def assert_matches(result, reference, tol=1e-9):
    for key, value in reference.items():
        assert result[key] == pytest.approx(value, abs=tol, rel=0), key


# -- paired ΔAUC against the independent implementation ---------------------------------------


@pytest.mark.parametrize(
    ("m", "n", "rho", "level"), [(40, 40, 0.6, 0.95), (37, 23, 0.2, 0.9), (5, 3, 0.8, 0.99)]
)
def test_delong_difference_matches_definition(m, n, rho, level):
    rng = np.random.default_rng(m * 100 + n)
    xa, ya, xb, yb = correlated_scores(rng, m, n, 1.0, 0.6, rho)
    result = delong_difference(xa, ya, xb, yb, level=level)
    assert_matches(result, reference_delong(xa, ya, xb, yb, level))
    assert result["n_absent"] == m and result["n_present"] == n and result["level"] == level
    assert result["degenerate"] is False


def test_delong_difference_with_ties_matches_definition():
    """Five-point ratings: many ties within and across the classes, ψ = ½ on each."""
    rng = np.random.default_rng(7)
    xa, ya, xb, yb = correlated_scores(rng, 60, 45, 1.0, 0.7, 0.5)
    ratings = [np.clip(np.round(v + 2.5), 1, 5) for v in (xa, ya, xb, yb)]
    assert len(np.unique(np.concatenate(ratings[:2]))) <= 5
    result = delong_difference(*ratings)
    assert_matches(result, reference_delong(*ratings))


def test_delong_difference_accepts_torch_and_lists():
    rng = np.random.default_rng(3)
    xa, ya, xb, yb = correlated_scores(rng, 20, 25, 1.0, 0.5, 0.3)
    from_numpy = delong_difference(xa, ya, xb, yb)
    from_torch = delong_difference(*(torch.from_numpy(v).float() for v in (xa, ya, xb, yb)))
    from_lists = delong_difference(*(v.tolist() for v in (xa, ya, xb, yb)))
    assert from_lists == from_numpy
    assert from_torch["delta"] == pytest.approx(from_numpy["delta"], abs=0.02)


def test_delong_pairs_every_pair_in_order():
    rng = np.random.default_rng(11)
    common = rng.normal(size=(2, 50))
    decisions = {
        name: (common[0] + rng.normal(size=50), common[1] + rng.normal(size=50) + shift)
        for name, shift in (("fbp", 1.0), ("ir", 1.4), ("dl", 0.7))
    }
    pairs = delong_pairs(decisions, level=0.9)
    assert list(pairs) == [("fbp", "ir"), ("fbp", "dl"), ("ir", "dl")]
    for (a, b), result in pairs.items():
        assert_matches(result, reference_delong(*decisions[a], *decisions[b], level=0.9))
    # Δ adds up around the loop
    total = pairs[("fbp", "ir")]["delta"] + pairs[("ir", "dl")]["delta"]
    assert total == pytest.approx(pairs[("fbp", "dl")]["delta"], abs=1e-12)


# -- degenerate comparisons -------------------------------------------------------------------


def test_both_perfectly_separated_is_exact_zero():
    x, y = np.arange(10.0), np.arange(10.0) + 20
    r = delong_difference(x, y, 2 * x, 3 * y)
    assert (r["delta"], r["se"], r["ci_low"], r["ci_high"], r["p_value"]) == (0, 0, 0, 0, 1.0)
    assert r["degenerate"] is True and r["auc_a"] == r["auc_b"] == 1.0
    assert math.isnan(r["correlation"])


def test_monotone_transform_ranks_alike():
    """b = exp(a) ranks every pair as a does: Δ = 0 exactly, with no variance."""
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=30), rng.normal(size=40) + 0.8
    r = delong_difference(x, y, np.exp(x), np.exp(y))
    assert r["delta"] == 0.0 and r["se"] == 0.0 and r["p_value"] == 1.0
    assert r["degenerate"] is True
    assert r["correlation"] == pytest.approx(1.0, abs=1e-12)


def test_separated_against_all_tied_is_exact_difference():
    x, y = np.arange(8.0), np.arange(8.0) + 10
    r = delong_difference(x, y, np.zeros(8), np.zeros(8))
    assert r["delta"] == 0.5 and r["se"] == 0.0 and r["p_value"] == 0.0
    assert r["ci_low"] == r["ci_high"] == 0.5 and r["degenerate"] is True


def test_one_modality_separated_other_not():
    """Only a's variance is 0: the difference still has b's variance, correlation NaN."""
    rng = np.random.default_rng(9)
    x, y = rng.normal(size=25), rng.normal(size=25) + 1.0
    xs, ys = np.arange(25.0), np.arange(25.0) + 100
    r = delong_difference(xs, ys, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = reference_delong(xs, ys, x, y)
    for key in ("delta", "se", "ci_low", "ci_high", "p_value", "se_b"):
        assert r[key] == pytest.approx(ref[key], abs=1e-9), key
    assert r["se"] == pytest.approx(r["se_b"], abs=1e-12) and r["se_a"] == 0.0
    assert math.isnan(r["correlation"]) and r["degenerate"] is False


# -- bad input --------------------------------------------------------------------------------


def test_mismatched_lengths_name_the_argument():
    a, b = np.zeros(5), np.ones(6)
    with pytest.raises(ValueError, match=r"t_absent_b has 4 values but t_absent_a has 5"):
        delong_difference(a, b, a[:4], b)
    with pytest.raises(ValueError, match=r"t_present_b has 7 values but t_present_a has 6"):
        delong_difference(a, b, a, np.ones(7))
    with pytest.raises(ValueError, match=r"decisions\['ir'\]\[1\] has 5 values"):
        delong_pairs({"fbp": (a, b), "ir": (a, b[:5])})


def test_bad_values_and_options():
    good = np.arange(5.0)
    with pytest.raises(ValueError, match=r"t_present_a\[2\] is nan"):
        delong_difference(good, np.array([1, 2, np.nan, 4.0, 5]), good, good)
    with pytest.raises(ValueError, match="t_absent_b needs at least 2"):
        delong_difference(good, good, good[:1], good)
    with pytest.raises(ValueError, match="level must be in"):
        delong_difference(good, good, good, good, level=1.5)
    with pytest.raises(ValueError, match="at least 2 modalities"):
        delong_pairs({"fbp": (good, good)})
    with pytest.raises(ValueError, match=r"decisions\['ir'\] must be a \(t_absent, t_present\)"):
        delong_pairs({"fbp": (good, good), "ir": good})
    with pytest.raises(ValueError, match="must be a dict"):
        delong_pairs([(good, good), (good, good)])


# -- coverage and null distribution by simulation ---------------------------------------------

REPLICATES = 400


def test_wald_interval_covers_the_true_difference():
    """Correlated bivariate-normal scores, AUC_k = Φ(μ_k/√2): coverage of ΔAUC at 95%."""
    rng = np.random.default_rng(20260)
    mu_a, mu_b, level = 1.2, 0.8, 0.95
    truth = NormalDist().cdf(mu_a / math.sqrt(2)) - NormalDist().cdf(mu_b / math.sqrt(2))
    covered = 0
    for _ in range(REPLICATES):
        r = delong_difference(*correlated_scores(rng, 50, 50, mu_a, mu_b, 0.6), level=level)
        covered += r["ci_low"] <= truth <= r["ci_high"]
    coverage = covered / REPLICATES
    se = math.sqrt(level * (1 - level) / REPLICATES)
    assert abs(coverage - level) <= Z * se, coverage


def test_p_value_is_uniform_under_the_null():
    """Equal AUCs, correlated modalities: P(p < α) ≈ α at α = 0.05 and 0.2."""
    rng = np.random.default_rng(20261)
    p = np.array(
        [
            delong_difference(*correlated_scores(rng, 50, 50, 1.0, 1.0, 0.5))["p_value"]
            for _ in range(REPLICATES)
        ]
    )
    for alpha in (0.05, 0.2):
        rate = np.mean(p < alpha)
        assert abs(rate - alpha) <= Z * math.sqrt(alpha * (1 - alpha) / REPLICATES), (alpha, rate)


# -- repeated splits --------------------------------------------------------------------------

P = 4
SHIFT = np.full(P, 0.5)  # the signal: a mean shift of the 4 features, ideal SNR 1


def lda_template(absent: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Hotelling template S⁻¹(ȳ − x̄) from (..., k, P) training images of each class."""
    k = absent.shape[-2]
    difference = present.mean(-2) - absent.mean(-2)
    ca = absent - absent.mean(-2, keepdims=True)
    cp = present - present.mean(-2, keepdims=True)
    pooled = (np.swapaxes(ca, -1, -2) @ ca + np.swapaxes(cp, -1, -2) @ cp) / (2 * k - 2)
    return np.linalg.solve(pooled, difference[..., None])[..., 0]


def test_auc(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Mann–Whitney AUC of the last axis of x (..., m) against y (..., n), by the kernel ψ."""
    greater = y[..., None, :] > x[..., :, None]
    tied = y[..., None, :] == x[..., :, None]
    return (greater + 0.5 * tied).mean(axis=(-2, -1))


test_auc.__test__ = False  # a helper, not a test


def test_snr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Decision-variable SNR (ȳ − x̄)/sqrt((s₀² + s₁²)/2) of the last axis."""
    spread = np.sqrt((x.var(-1, ddof=1) + y.var(-1, ddof=1)) / 2)
    return (y.mean(-1) - x.mean(-1)) / spread


test_snr.__test__ = False


def expected_test_performance(rng, n_train: int, n_test: int, draws: int) -> dict:
    """E[test AUC] and E[test SNR] of a template trained on n_train images per class.

    Independent training sets from the population; the data are N(0, I) and N(Δ, I), so a
    template w gives decision variables N(0, wᵀw) and N(wᵀΔ, wᵀw): AUC(w) = Φ(d/√2) with
    d = wᵀΔ/√(wᵀw) exactly, and the test SNR of n_test images per class is drawn from those.
    """
    from scipy import stats

    w = lda_template(
        rng.normal(size=(draws, n_train, P)), rng.normal(size=(draws, n_train, P)) + SHIFT
    )
    d = w @ SHIFT / np.sqrt((w * w).sum(-1))
    x = rng.normal(size=(draws, n_test))
    y = rng.normal(size=(draws, n_test)) + d[:, None]
    return {
        "auc": float(stats.norm.cdf(d / math.sqrt(2)).mean()),
        "snr": float(test_snr(x, y).mean()),
    }


def split_studies(rng, datasets: int, per_class: int, train_per_class: int, splits: int):
    """Per-split test AUC and SNR (datasets, splits) of K random splits of each dataset."""
    absent = rng.normal(size=(datasets, 1, per_class, P))
    present = rng.normal(size=(datasets, 1, per_class, P)) + SHIFT
    shape = (datasets, splits, per_class)
    order_a = np.argsort(rng.random(shape), axis=-1)[..., None]
    order_p = np.argsort(rng.random(shape), axis=-1)[..., None]
    absent = np.take_along_axis(absent, order_a, axis=2)
    present = np.take_along_axis(present, order_p, axis=2)
    k = train_per_class
    w = lda_template(absent[:, :, :k], present[:, :, :k])[..., None]
    x, y = (absent[:, :, k:] @ w)[..., 0], (present[:, :, k:] @ w)[..., 0]
    return {"auc": test_auc(x, y), "snr": test_snr(x, y)}


def split_coverage(seed: int, datasets: int, per_class: int, train_per_class: int, splits: int):
    """Coverage of the corrected and the naive interval for E[test AUC] and E[test SNR]."""
    from scipy import stats

    rng = np.random.default_rng(seed)
    test_per_class = per_class - train_per_class
    truth = expected_test_performance(rng, train_per_class, test_per_class, 40_000)
    values = split_studies(rng, datasets, per_class, train_per_class, splits)
    t = stats.t.ppf(0.975, splits - 1)
    coverage = {}
    for name, per_split in values.items():
        corrected = naive = 0
        for row in per_split:
            r = repeated_split_interval(
                row, n_train=2 * train_per_class, n_test=2 * test_per_class, level=0.95
            )
            corrected += r["ci_low"] <= truth[name] <= r["ci_high"]
            naive += abs(r["mean"] - truth[name]) <= t * r["sd"] / math.sqrt(splits)
        coverage[name] = (corrected / datasets, naive / datasets)
    return coverage


def check_split_coverage(coverage: dict, datasets: int, slack: float = 0.0) -> None:
    """Corrected interval within ``slack`` + 3.5 SE of 95%; the naive one clearly below."""
    se = math.sqrt(0.95 * 0.05 / datasets)
    for name, (corrected, naive) in coverage.items():
        assert abs(corrected - 0.95) <= slack + Z * se, (name, corrected)
        assert naive < 0.95 - slack - Z * se, (name, naive)  # the overlap of the splits ignored


def test_repeated_split_interval_covers():
    """200 datasets of 100 + 100 images, K = 10 splits of 50 + 50 training images each.

    With 10,000 datasets this model gives a corrected coverage of 0.938 (AUC) and 0.939 (SNR),
    and a naive one of 0.47 (SE 0.002).
    """
    coverage = split_coverage(seed=2027, datasets=200, per_class=100, train_per_class=50, splits=10)
    check_split_coverage(coverage, 200)


@pytest.mark.slow
@pytest.mark.parametrize("train_per_class", [30, 50, 70])
def test_repeated_split_interval_covers_large(train_per_class):
    """2000 datasets per split fraction. The correction is a heuristic: with 10,000 datasets
    its coverage is 0.967 / 0.938 / 0.933 (AUC) and 0.970 / 0.939 / 0.938 (SNR) for 30, 50 and
    70 training images per class of 100, so it is allowed 0.025 beside the sampling error."""
    coverage = split_coverage(
        seed=2028 + train_per_class,
        datasets=2000,
        per_class=100,
        train_per_class=train_per_class,
        splits=10,
    )
    check_split_coverage(coverage, 2000, slack=0.025)


def test_repeated_split_interval_formula():
    values = np.array([0.81, 0.79, 0.84, 0.80, 0.78, 0.83])
    r = repeated_split_interval(values, n_train=120, n_test=80, level=0.9)
    mean, s2, k = values.sum() / 6, ((values - values.sum() / 6) ** 2).sum() / 5, 6
    se = math.sqrt((1 / k + 80 / 120) * s2)
    assert r["mean"] == pytest.approx(mean, abs=1e-15)
    assert r["sd"] == pytest.approx(math.sqrt(s2), abs=1e-15)
    assert r["se"] == pytest.approx(se, abs=1e-15)
    # t quantile of 5 degrees of freedom at 0.95 from its density, integrated numerically
    grid = np.linspace(0.0, r["ci_high"] - mean, 200_001) / se
    density = (1 + grid**2 / 5) ** -3 / (
        math.sqrt(5) * math.gamma(2.5) / math.gamma(3) * math.sqrt(math.pi)
    )
    assert 0.5 + np.trapezoid(density, grid) == pytest.approx(0.95, abs=1e-8)
    assert r["ci_high"] - mean == pytest.approx(mean - r["ci_low"], abs=1e-15)
    assert (r["n_splits"], r["n_train"], r["n_test"], r["method"]) == (
        6,
        120,
        80,
        "corrected-resampled-t",
    )


def test_repeated_split_interval_bad_input():
    with pytest.raises(ValueError, match="values needs at least 2"):
        repeated_split_interval([0.8], n_train=10, n_test=10)
    with pytest.raises(ValueError, match="n_train must be an integer >= 1"):
        repeated_split_interval([0.8, 0.9], n_train=0, n_test=10)
    with pytest.raises(ValueError, match="n_test must be an integer >= 1"):
        repeated_split_interval([0.8, 0.9], n_train=10, n_test=2.5)
    with pytest.raises(ValueError, match=r"values\[1\] is inf"):
        repeated_split_interval([0.8, np.inf], n_train=10, n_test=10)
    r = repeated_split_interval([0.8, 0.8, 0.8], n_train=10, n_test=10)
    assert r["sd"] == r["se"] == 0.0 and r["ci_low"] == r["ci_high"] == 0.8

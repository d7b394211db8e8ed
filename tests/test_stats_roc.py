"""Empirical AUC, DeLong and bootstrap intervals, ROC curve and decision SNR against references
computed another way: direct O(m·n) pair sums, Monte Carlo replicates of binormal data, and
coverage simulations at a known AUC Φ(d/√2)."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
import torch
from scipy import special
from scipy import stats as sps

from torchstereo.io.roc import ROC_COLUMNS, write_roc_csv
from torchstereo.stats import (
    AUCResult,
    auc_from_snr,
    bootstrap_auc_interval,
    decision_snr,
    delong_interval,
    empirical_auc,
    placement_values,
    plot_roc,
    roc_curve,
    summarize_decisions,
)
from torchstereo.stats.roc import _auc_along_last_axis, _ResampleAUC

LEVEL = 0.95


def _psi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """ψ(xᵢ, yⱼ) for every pair, (m, n): 1 if y > x, ½ if tied, 0 otherwise."""
    return (y[None, :] > x[:, None]) + 0.5 * (y[None, :] == x[:, None])


def _binormal(rng: np.random.Generator, m: int, n: int, d: float):
    return rng.standard_normal(m), rng.standard_normal(n) + d


def _coverage(m, n, d, replicates, interval, seed=0):
    """Fraction of binormal replicates whose interval holds the true AUC Φ(d/√2)."""
    truth = auc_from_snr(d)
    rng = np.random.default_rng(seed)
    hits = 0
    for r in range(replicates):
        low, high = interval(*_binormal(rng, m, n, d), r)[:2]
        hits += low <= truth <= high
    return hits / replicates


def _binomial_se(replicates: int, level: float = LEVEL) -> float:
    return math.sqrt(level * (1 - level) / replicates)


# --- empirical AUC -----------------------------------------------------------------------------
@pytest.mark.parametrize("m, n, seed", [(7, 7, 0), (13, 29, 1), (40, 3, 2), (1, 1, 3)])
def test_auc_equals_direct_pair_sum_with_ties(m, n, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.integers(0, 5, m).astype(float), rng.integers(1, 6, n).astype(float)
    direct = _psi(x, y).sum() / (m * n)
    assert abs(empirical_auc(x, y) - direct) <= 1e-15
    if m > 1 and n > 1:  # scipy's own Mann–Whitney U of the present values against the absent
        assert empirical_auc(x, y) == pytest.approx(
            sps.mannwhitneyu(y, x).statistic / (m * n), abs=1e-15
        )


def test_auc_accepts_numpy_torch_and_lists():
    x, y = [0.5, 2.0, 1.0, 3.0], [1.0, 4.0, 2.5]
    expected = _psi(np.array(x), np.array(y)).mean()
    for xs, ys in [
        (x, y),
        (np.array(x, dtype=np.float32), np.array(y)),
        (torch.tensor(x), torch.tensor(y, dtype=torch.float64)),
        (tuple(x), np.array(y, dtype=np.float16)),
    ]:
        assert empirical_auc(xs, ys) == expected
    assert empirical_auc(np.array([0, 2, 1]), [1, 3]) == 0.75  # integers


def test_auc_perfect_separation_all_tied_and_reversed():
    x, y = np.arange(5.0), np.arange(10.0, 17.0)
    assert empirical_auc(x, y) == 1.0
    assert empirical_auc(y, x) == 0.0
    assert empirical_auc(np.full(4, 2.5), np.full(9, 2.5)) == 0.5


def test_huge_offset_changes_nothing():
    """1e12 + multiples of 2⁻¹⁰ are exact in float64: every statistic equals the unshifted one."""
    rng = np.random.default_rng(5)
    x, y = (np.round(v * 1024) / 1024 for v in _binormal(rng, 300, 200, 1.0))
    shifted = (1e12 + x, 1e12 + y)
    assert np.array_equal(1e12 + x - 1e12, x)  # the test data are exact
    assert empirical_auc(*shifted) == empirical_auc(x, y)
    assert delong_interval(*shifted) == delong_interval(x, y)
    for a, b in zip(roc_curve(*shifted)[:2], roc_curve(x, y)[:2]):
        assert np.array_equal(a, b)
    assert decision_snr(*shifted) == pytest.approx(decision_snr(x, y), rel=1e-13)


# --- DeLong ------------------------------------------------------------------------------------
def test_placement_values_and_delong_variance_equal_direct_sums():
    rng = np.random.default_rng(11)
    m, n = 37, 52
    x, y = rng.integers(0, 12, m).astype(float), rng.integers(2, 14, n).astype(float)
    psi = _psi(x, y)
    v10_direct, v01_direct = psi.mean(axis=0), psi.mean(axis=1)  # per present, per absent
    v10, v01 = placement_values(x, y)
    np.testing.assert_allclose(v10, v10_direct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v01, v01_direct, rtol=0, atol=1e-12)
    auc = psi.mean()
    s10 = ((v10_direct - auc) ** 2).sum() / (n - 1)
    s01 = ((v01_direct - auc) ** 2).sum() / (m - 1)
    se = delong_interval(x, y)[2]
    assert se**2 == pytest.approx(s10 / n + s01 / m, rel=1e-12)


def test_delong_variance_matches_monte_carlo_variance():
    m, n, d, replicates = 40, 60, 1.0, 2000
    rng = np.random.default_rng(21)
    aucs, variances = np.empty(replicates), np.empty(replicates)
    for r in range(replicates):
        x, y = _binormal(rng, m, n, d)
        aucs[r] = empirical_auc(x, y)
        variances[r] = delong_interval(x, y)[2] ** 2
    ratio = variances.mean() / aucs.var(ddof=1)
    # relative standard error of a sample variance (Â is close to normal) and of the mean
    rel_se = math.sqrt(2 / (replicates - 1) + variances.var() / variances.mean() ** 2 / replicates)
    assert abs(ratio - 1) < 4 * rel_se, (ratio, rel_se)


def _delong(scale):
    return lambda x, y, r: delong_interval(x, y, LEVEL, scale=scale)


@pytest.mark.parametrize("m, n, d", [(50, 50, 1.0), (500, 500, 3.29)])  # AUC 0.760 and 0.990
def test_delong_interval_coverage(m, n, d):
    replicates = 2000
    coverage = _coverage(m, n, d, replicates, _delong("logit"))
    assert abs(coverage - LEVEL) < 4 * _binomial_se(replicates), coverage


def test_logit_scale_keeps_coverage_near_auc_one_where_the_auc_scale_fails():
    """Why the interval is built on the logit scale: at AUC 0.99 with m = 60, n = 40, the
    interval Â ± z·SE clipped to [0, 1] misses far more often than 1 − level (Â is skewed and
    its SE shrinks as Â → 1), while the logit interval stays close to the level."""
    replicates = 1000
    se = _binomial_se(replicates)
    on_auc = _coverage(60, 40, 3.29, replicates, _delong("auc"), seed=3)
    on_logit = _coverage(60, 40, 3.29, replicates, _delong("logit"), seed=3)
    assert on_auc < LEVEL - 4 * se, on_auc
    assert on_logit - on_auc > 4 * math.sqrt(2) * se, (on_logit, on_auc)


@pytest.mark.parametrize(
    "x, y, auc",
    [
        (np.arange(5.0), np.arange(10.0, 18.0), 1.0),
        (np.arange(10.0, 18.0), np.arange(5.0), 0.0),
        (np.full(6, -1.0), np.full(9, -1.0), 0.5),
    ],
)
def test_degenerate_samples_get_the_pairs_bound_not_a_zero_width_interval(x, y, auc):
    q = ((1 - LEVEL) / 2) ** (1 / min(x.size, y.size))
    expected = {1.0: (q, 1.0), 0.0: (0.0, 1 - q), 0.5: (q / 2, 1 - q / 2)}[auc]
    low, high, se = delong_interval(x, y, LEVEL)
    assert (low, high) == pytest.approx(expected, abs=1e-15)
    assert high - low > 0.4 and math.isnan(se)
    assert bootstrap_auc_interval(x, y, LEVEL) == pytest.approx(expected, abs=1e-15)
    result = summarize_decisions(x, y)
    assert result.auc == auc and result.interval == "pairs-bound"


def test_pairs_bound_keeps_the_level_where_separation_is_common():
    """At AUC 0.9977 with m = n = 30 about half the samples separate perfectly; with the
    fallback the coverage of the whole procedure is at least the level."""
    replicates = 1000
    d = 4.0
    rng = np.random.default_rng(8)
    separated = sum(
        empirical_auc(*_binormal(rng, 30, 30, d)) == 1.0 for _ in range(replicates // 4)
    )
    assert separated > replicates // 16  # the fallback is exercised
    coverage = _coverage(30, 30, d, replicates, _delong("logit"), seed=9)
    assert coverage > LEVEL - 4 * _binomial_se(replicates), coverage


# --- bootstrap ---------------------------------------------------------------------------------
def test_bootstrap_is_seeded_and_agrees_with_delong():
    rng = np.random.default_rng(4)
    x, y = _binormal(rng, 200, 150, 1.0)
    resamples = 3000
    first = bootstrap_auc_interval(x, y, n_resamples=resamples, seed=7, method="percentile")
    again = bootstrap_auc_interval(x, y, n_resamples=resamples, seed=7, method="percentile")
    other = bootstrap_auc_interval(x, y, n_resamples=resamples, seed=8, method="percentile")
    assert first == again and first != other
    low, high, se = delong_interval(x, y)
    # each percentile end is a sample quantile of B resamples: sd ≈ sqrt(p(1 − p)/B)/φ(z)·SE
    z = special.ndtri(0.975)
    quantile_sd = math.sqrt(0.025 * 0.975 / resamples) / sps.norm.pdf(z) * se
    assert (first[1] - first[0]) == pytest.approx(2 * z * se, abs=4 * math.sqrt(2) * quantile_sd)
    assert first[0] < empirical_auc(x, y) < first[1]
    bca = bootstrap_auc_interval(x, y, n_resamples=1000, seed=7)
    assert bca[0] < empirical_auc(x, y) < bca[1] and bca != first


def test_resample_statistic_equals_the_ranks_of_the_resampled_values():
    """The bootstrap's count-based statistic against Mann–Whitney of the materialised values,
    for resamples (both classes drawn) and jackknife sets (one class drawn, the other whole)."""
    rng = np.random.default_rng(14)
    x = np.sort(rng.integers(0, 9, 23).astype(float))
    y = np.sort(rng.integers(2, 12, 17).astype(float))
    statistic = _ResampleAUC(x, y)
    ix, iy = rng.integers(0, 23, (50, 23)), rng.integers(0, 17, (50, 17))
    assert np.array_equal(statistic(ix, iy), _auc_along_last_axis(x[ix], y[iy]))
    leave_one_out = np.array([np.delete(np.arange(17), j) for j in range(17)])
    assert np.array_equal(
        statistic(np.arange(23), leave_one_out), _auc_along_last_axis(x, y[leave_one_out])
    )
    assert statistic(np.arange(23), np.arange(17)) == empirical_auc(x, y)


def test_bootstrap_coverage_few_replicates():
    replicates = 400
    coverage = _coverage(
        30,
        30,
        1.0,
        replicates,
        lambda x, y, r: bootstrap_auc_interval(x, y, n_resamples=499, seed=r, method="percentile"),
    )
    assert abs(coverage - LEVEL) < 4 * _binomial_se(replicates), coverage


@pytest.mark.slow
@pytest.mark.parametrize("m, n, d", [(50, 50, 1.0), (500, 500, 3.29)])
def test_bootstrap_bca_coverage(m, n, d):
    replicates = 1000
    coverage = _coverage(
        m, n, d, replicates, lambda x, y, r: bootstrap_auc_interval(x, y, n_resamples=999, seed=r)
    )
    assert abs(coverage - LEVEL) < 4 * _binomial_se(replicates), coverage


# --- ROC curve ---------------------------------------------------------------------------------
def test_roc_trapezoid_area_is_the_auc():
    rng = np.random.default_rng(2)
    # m, n powers of two: every fraction and trapezoid is exact in float64, so equality is exact
    x, y = rng.integers(0, 20, 64).astype(float), rng.integers(5, 25, 128).astype(float)
    fpr, tpr, _ = roc_curve(x, y)
    assert np.trapezoid(tpr, fpr) == empirical_auc(x, y)
    x, y = _binormal(rng, 333, 77, 0.7)
    fpr, tpr, _ = roc_curve(np.round(x, 1), np.round(y, 1))
    assert np.trapezoid(tpr, fpr) == pytest.approx(empirical_auc(np.round(x, 1), np.round(y, 1)))


def test_roc_points_endpoints_and_monotone():
    rng = np.random.default_rng(3)
    x, y = rng.integers(0, 8, 31).astype(float), rng.integers(3, 11, 17).astype(float)
    fpr, tpr, thresholds = roc_curve(x, y)
    assert (fpr[0], tpr[0], thresholds[0]) == (0.0, 0.0, np.inf)
    assert (fpr[-1], tpr[-1]) == (1.0, 1.0)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    assert np.all(np.diff(thresholds) < 0)
    assert np.array_equal(thresholds[1:], np.unique(np.concatenate([x, y]))[::-1])
    for k, t in enumerate(thresholds):
        assert fpr[k] == np.mean(x >= t) and tpr[k] == np.mean(y >= t)


def test_roc_all_tied_is_the_diagonal():
    fpr, tpr, thresholds = roc_curve(np.zeros(3), np.zeros(5))
    assert np.array_equal(fpr, [0, 1]) and np.array_equal(tpr, [0, 1])
    assert np.trapezoid(tpr, fpr) == 0.5


def test_write_roc_csv_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(6)
    x, y = _binormal(rng, 50, 80, 1.2)
    path = write_roc_csv(tmp_path / "run" / "roc.csv", x, y)
    assert path.read_text().splitlines()[0] == ",".join(ROC_COLUMNS)
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    for column, expected in zip(table.T, roc_curve(x, y)):
        assert np.array_equal(column, expected)
    write_roc_csv(path, x[:10], y[:10])  # replaced, and no temporary file left beside it
    assert np.loadtxt(path, delimiter=",", skiprows=1).shape[0] == 21
    assert sorted(p.name for p in path.parent.iterdir()) == ["roc.csv"]
    with pytest.raises(ValueError, match=r"t_absent\[2\]"):
        write_roc_csv(path, [0.0, 1.0, np.nan], y)
    assert np.loadtxt(path, delimiter=",", skiprows=1).shape[0] == 21


def test_plot_roc_axes_and_legend():
    from matplotlib.figure import Figure

    x, y = np.array([0.0, 1.0, 2.0]), np.array([1.0, 3.0])
    fpr, tpr, _ = roc_curve(x, y)
    ax = Figure().add_subplot()
    curve = plot_roc(ax, fpr, tpr, auc=0.75, ci=(0.5, 0.9), label="CHO")
    assert np.array_equal(curve.get_xdata(), fpr)
    assert ax.get_xlabel() == "false-positive fraction"
    assert ax.get_ylabel() == "true-positive fraction"
    assert ax.get_aspect() == 1.0
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == ["CHO, AUC = 0.750 [0.500, 0.900]", "chance"]
    assert np.array_equal(ax.get_lines()[1].get_xydata(), [[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="fpr and tpr"):
        plot_roc(ax, fpr, tpr[:-1])


# --- decision SNR and the summary --------------------------------------------------------------
def test_decision_snr_binormal_within_its_standard_error():
    m, n, d = 20000, 30000, 1.3
    x, y = _binormal(np.random.default_rng(12), m, n, d)
    # delta method: Var(ȳ − x̄) plus d²·Var(s)/σ², Var(s²) = (1/2)(1/(m − 1) + 1/(n − 1))
    se = math.sqrt(1 / m + 1 / n + d**2 / 8 * (1 / (m - 1) + 1 / (n - 1)))
    assert abs(decision_snr(x, y) - d) < 4 * se
    direct = (y.mean() - x.mean()) / math.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)
    assert decision_snr(x, y) == pytest.approx(direct, rel=1e-12)


def test_decision_snr_of_constant_classes():
    assert decision_snr([1.0, 1.0], [1.0, 1.0]) == 0.0
    assert decision_snr([1.0, 1.0], [2.0, 2.0]) == math.inf
    assert decision_snr([2.0, 2.0], [1.0, 1.0]) == -math.inf


def test_summarize_decisions_fields_and_attrs():
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(13)
    x, y = _binormal(rng, 120, 80, 1.0)
    result = summarize_decisions(torch.from_numpy(x), y.tolist(), level=0.9)
    assert isinstance(result, AUCResult)
    assert result.auc == empirical_auc(x, y) and result.interval == "delong"
    assert (result.ci_low, result.ci_high, result.se) == delong_interval(x, y, 0.9)
    assert (result.n_absent, result.n_present, result.level) == (120, 80, 0.9)
    assert result.snr_test == decision_snr(x, y)
    assert result.auc_from_snr_test == auc_from_snr(result.snr_test)
    boot = summarize_decisions(x, y, interval="bootstrap", seed=3, n_resamples=500)
    assert boot.interval == "bootstrap-BCa" and math.isnan(boot.se)
    assert (boot.ci_low, boot.ci_high) == bootstrap_auc_interval(x, y, n_resamples=500, seed=3)
    with h5py.File("attrs.h5", "w", driver="core", backing_store=False) as handle:
        handle.attrs.update(result.attrs())
        assert dict(handle.attrs) == result.attrs()
    assert set(result.attrs()) == {
        "auc", "ci_low", "ci_high", "se", "interval", "level", "n_absent", "n_present",
        "snr_test", "auc_from_snr_test",
    }  # fmt: skip


def test_docstring_examples_run():
    import torchstereo.io.roc
    import torchstereo.stats.roc

    for module in (torchstereo.stats.roc, torchstereo.io.roc):
        assert doctest.testmod(module).failed == 0, module.__name__


# --- bad input ---------------------------------------------------------------------------------
GOOD = [0.0, 1.0, 2.0]


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: empirical_auc([], GOOD), r"t_absent needs at least 1"),
        (lambda: empirical_auc(GOOD, np.float64(1.0)), r"t_present must be 1-D.*shape \(\)"),
        (lambda: empirical_auc(np.zeros((2, 2)), GOOD), r"t_absent must be 1-D.*\(2, 2\)"),
        (lambda: empirical_auc(GOOD, [0.0, 1.0, 2.0, np.nan]), r"t_present\[3\] is nan"),
        (lambda: roc_curve([np.inf, 1.0], GOOD), r"t_absent\[0\] is inf"),
        (lambda: empirical_auc(np.array(GOOD) + 1j, GOOD), r"t_absent must be real"),
        (lambda: empirical_auc(GOOD, torch.zeros(3, dtype=torch.complex64)), r"t_present .*real"),
        (lambda: empirical_auc(["a", "b"], GOOD), r"t_absent must hold real numbers"),
        (lambda: delong_interval([1.0], GOOD), r"t_absent needs at least 2"),
        (lambda: bootstrap_auc_interval(GOOD, [1.0]), r"t_present needs at least 2"),
        (lambda: decision_snr(GOOD, [1.0]), r"t_present needs at least 2"),
        (lambda: summarize_decisions([1.0], GOOD), r"t_absent needs at least 2"),
        (lambda: delong_interval(GOOD, GOOD, 1.0), r"level must be in \(0, 1\)"),
        (lambda: delong_interval(GOOD, GOOD, 0.0), r"level must be in \(0, 1\)"),
        (lambda: bootstrap_auc_interval(GOOD, GOOD, math.nan), r"level must be in \(0, 1\)"),
        (lambda: summarize_decisions(GOOD, GOOD, level=1.5), r"level must be in \(0, 1\)"),
        (lambda: bootstrap_auc_interval(GOOD, GOOD, n_resamples=0), r"n_resamples must be >= 1"),
        (lambda: bootstrap_auc_interval(GOOD, GOOD, n_resamples=2.5), r"n_resamples must be an"),
        (lambda: bootstrap_auc_interval(GOOD, GOOD, method="jackknife"), r"method must be one"),
        (lambda: delong_interval(GOOD, GOOD, scale="probit"), r"scale must be one of"),
        (lambda: summarize_decisions(GOOD, GOOD, interval="wald"), r"interval must be one of"),
        (
            lambda: summarize_decisions([1.0], GOOD, interval="bootstrap", n_resamples=0),
            r"n_resamples must be >= 1",
        ),
    ],
)
def test_bad_input_names_the_parameter(call, match):
    with pytest.raises(ValueError, match=match):
        call()

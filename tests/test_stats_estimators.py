"""Hotelling SNR, estimators, intervals and figures of merit against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import stats as sps

from torchstereo.stats import (
    CovarianceAccumulator,
    RankTruncationWarning,
    SNRResult,
    auc_from_snr,
    chi2_interval,
    chi2_interval_rootfind,
    gamma2,
    gamma_unbiased,
    hotelling_form,
    mafc_percent_correct,
    mean_difference,
    min_images,
    ncf_interval,
    snr_known_difference,
    snr_theoretical,
    snr_unknown_means,
)


def _spd(p: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(p, p, generator=g, dtype=torch.float64)
    return a @ a.T / p + 0.5 * torch.eye(p, dtype=torch.float64)


def _pinv_reference(delta: torch.Tensor, k: torch.Tensor, rtol: float = 1e-4):
    """``(ΔᵀK⁺Δ, K⁺Δ, rank)`` by NumPy's SVD pseudo-inverse, singular values ≤ rtol·σmax
    dropped (for a covariance the singular values are the eigenvalues)."""
    kn, dn = k.numpy(), delta.numpy()
    template = np.linalg.pinv(kn, rcond=rtol) @ dn
    rank = np.linalg.matrix_rank(kn, tol=rtol * np.linalg.norm(kn, 2))
    return float(dn @ template), torch.from_numpy(template), int(rank)


def _gaussian_accumulators(p, m, n, delta, seed, *, duplicate=False, perturb=0.0):
    """Absent/present accumulators of white-noise images; optionally both views identical."""
    g = torch.Generator().manual_seed(seed)
    data = [torch.randn(m, p, generator=g, dtype=torch.float64)]
    data.append(torch.randn(n, p, generator=g, dtype=torch.float64) + delta)
    if duplicate:  # the same images as without duplication, then the perturbation
        data = [
            torch.cat([x, x + perturb * torch.randn(x.shape, generator=g, dtype=torch.float64)], 1)
            for x in data
        ]
    return tuple(CovarianceAccumulator(x.shape[1]).update(x) for x in data)


# --- Hotelling form ----------------------------------------------------------------------------
def test_white_noise_snr_closed_form():
    delta = torch.tensor([0.3, -1.2, 0.4, 2.0], dtype=torch.float64)
    result = snr_theoretical(delta, 4.0 * torch.eye(4))
    assert result.snr == pytest.approx(float(delta.norm()) / 2.0, rel=1e-14)
    assert torch.allclose(result.template, delta.double() / 4.0, rtol=1e-14, atol=0)
    assert (result.rank, result.p, result.gamma, result.estimator) == (4, 4, None, "theoretical")
    assert result.ci_low == result.ci_high == result.snr
    assert result.auc == pytest.approx(sps.norm.cdf(result.snr / math.sqrt(2)), rel=1e-14)


def test_hotelling_form_matches_pinv_reference():
    k = _spd(40, seed=1)
    delta = torch.randn(40, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    fast, (t, template, rank) = hotelling_form(delta, k), _pinv_reference(delta, k)
    assert fast.rank == rank == 40
    assert fast.t == pytest.approx(t, rel=1e-10)
    assert fast.t == pytest.approx(float(delta @ torch.linalg.solve(k, delta)), rel=1e-10)
    assert torch.allclose(fast.template, template, rtol=1e-9, atol=1e-12)
    # rank-deficient: project onto 25 eigen-directions
    vals, vecs = torch.linalg.eigh(k)
    low = vecs[:, 15:] @ torch.diag(vals[15:]) @ vecs[:, 15:].T
    low = (low + low.T) / 2
    assert hotelling_form(delta, low).infinite  # a random Δ leaves the range of K
    inside = low @ delta  # in the range: T does not depend on how the pixels are scaled
    fast, (t, template, rank) = hotelling_form(inside, low), _pinv_reference(inside, low)
    assert fast.rank == rank == 25 and not fast.infinite
    assert fast.t == pytest.approx(t, rel=1e-9)
    # the template may differ from K⁺Δ by directions of zero variance only
    assert torch.allclose(low @ fast.template, low @ template, rtol=1e-8, atol=1e-10)


def test_cholesky_shortcut_equals_eigendecomposition_path(monkeypatch):
    k = _spd(30, seed=14)
    delta = torch.linspace(-2, 1, 30, dtype=torch.float64)
    fast = hotelling_form(delta, k)
    real = torch.linalg.cholesky_ex
    monkeypatch.setattr(torch.linalg, "cholesky_ex", lambda a: (real(a)[0], torch.tensor(1)))
    via_eigh = hotelling_form(delta, k)  # a failed factorization falls back to eigh
    assert fast.rank == via_eigh.rank == 30
    assert fast.t == pytest.approx(via_eigh.t, rel=1e-12)
    assert torch.allclose(fast.template, via_eigh.template, rtol=1e-11, atol=1e-13)


def test_theoretical_accepts_rank_deficient_covariance():
    # stereo at beta = 0: data [x; x], K = [[C, C], [C, C]], delta = [d; d]
    c, d = _spd(10, seed=3), torch.linspace(-1, 1, 10, dtype=torch.float64)
    big = torch.cat([torch.cat([c, c], 1), torch.cat([c, c], 1)], 0)
    single = snr_theoretical(d, c)
    stereo = snr_theoretical(torch.cat([d, d]), big)
    assert stereo.rank == 10 and stereo.p == 20
    assert stereo.snr == pytest.approx(single.snr, rel=1e-10)


@pytest.mark.parametrize("estimator", ["known_difference", "pooled", "unknown_means"])
def test_duplicated_views_give_exactly_the_single_view_snr(estimator):
    p, m, n = 12, 80, 70
    delta = torch.linspace(0.1, 0.5, p, dtype=torch.float64)
    single = _gaussian_accumulators(p, m, n, delta, seed=4)
    double = _gaussian_accumulators(p, m, n, delta, seed=4, duplicate=True)
    d2 = torch.cat([delta, delta])
    if estimator == "known_difference":
        a, b = snr_known_difference(delta, single[0]), snr_known_difference(d2, double[0])
    elif estimator == "pooled":
        a, b = snr_known_difference(delta, *single), snr_known_difference(d2, *double)
    else:
        a, b = snr_unknown_means(*single), snr_unknown_means(*double)
    assert (a.rank, b.rank, b.p) == (p, p, 2 * p)
    for name in ("snr", "snr_biased", "snr2_unbiased", "ci_low", "ci_high"):
        assert getattr(b, name) == pytest.approx(getattr(a, name), rel=1e-6), name
    assert b.template.shape == (2 * p,)
    # the template splits evenly over the two identical views
    assert torch.allclose(b.template[:p], a.template / 2, rtol=1e-6, atol=1e-9)


def test_near_duplicates_are_finite_and_stable_under_rtol():
    p, m, n = 12, 80, 70
    delta = torch.linspace(0.1, 0.5, p, dtype=torch.float64)
    single = snr_unknown_means(*_gaussian_accumulators(p, m, n, delta, seed=5))
    near = _gaussian_accumulators(p, m, n, delta, seed=5, duplicate=True, perturb=1e-6)
    values = []
    for rtol in (1e-4, 1e-6, 1e-8):  # cuts the 1e-12 variance of the perturbation
        with pytest.warns(RankTruncationWarning):  # (N − 2)/p = 6.2 < 10
            r = snr_unknown_means(*near, rtol=rtol)
        assert r.rank == p and r.rank_structural == 2 * p
        assert math.isfinite(r.snr) and math.isfinite(r.ci_high)
        values.append(r.snr)
    assert max(values) == pytest.approx(min(values), rel=1e-6)
    assert values[0] == pytest.approx(single.snr, rel=1e-4)
    # the structural rule keeps the perturbation: real (tiny) variance, 2p directions
    kept = snr_unknown_means(*near)
    assert kept.rank == 2 * p and math.isfinite(kept.snr) and kept.ci_low < kept.ci_high


def test_hotelling_form_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(3, 3\) matrix; got shape \(3, 4\)"):
        hotelling_form(torch.ones(3), torch.ones(3, 4))
    with pytest.raises(ValueError, match="shape \\(p,\\)"):
        hotelling_form(torch.ones(3, 1), torch.eye(3))
    with pytest.raises(ValueError, match="delta contains NaN"):
        hotelling_form(torch.tensor([1.0, float("nan")]), torch.eye(2))
    with pytest.raises(ValueError, match="covariance contains NaN"):
        hotelling_form(torch.ones(2), torch.tensor([[1.0, float("inf")], [float("inf"), 1.0]]))
    with pytest.raises(ValueError, match="symmetric"):
        hotelling_form(torch.ones(2), torch.tensor([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="positive semi-definite"):
        hotelling_form(torch.ones(2), torch.diag(torch.tensor([1.0, -0.5])))
    with pytest.raises(ValueError, match="no positive eigenvalue"):
        hotelling_form(torch.ones(2), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="rtol"):
        hotelling_form(torch.ones(2), torch.eye(2), rtol=0.0)


# --- estimators: validation ----------------------------------------------------------------------
def test_too_few_images_say_how_many_are_needed():
    p = 6
    delta = torch.full((p,), 0.5, dtype=torch.float64)
    absent, present = _gaussian_accumulators(p, 7, 3, delta, seed=6)  # m - 1 = 6 = rank
    with pytest.raises(ValueError, match=r"rank \+ 2 = 8 images.*got 7 \(signal-absent\)"):
        snr_known_difference(delta, absent)
    assert snr_known_difference(delta, absent, present).rank == p  # pooled: k = 9 > 6
    absent, present = _gaussian_accumulators(p, 4, 5, delta, seed=7)  # N = 9 < rank + 4 = 10
    with pytest.raises(ValueError, match=r"rank \+ 4 = 10 images in all.*got N = 9"):
        snr_unknown_means(absent, present)
    absent, present = _gaussian_accumulators(p, 5, 5, delta, seed=7)  # N = 10: just enough
    assert math.isfinite(snr_unknown_means(absent, present).ci_high)
    absent, present = _gaussian_accumulators(p, 3, 3, delta, seed=7)  # N - 1 = 5 < 6 = p
    with pytest.raises(ValueError, match=r"rank \+ 2 = .* images"):
        snr_known_difference(delta, absent, present)
    with pytest.raises(ValueError, match="at least 3 signal-absent images"):
        snr_known_difference(delta, CovarianceAccumulator(p).update(torch.zeros(2, p)))
    with pytest.raises(ValueError, match="m, n >= 1"):
        snr_unknown_means(absent, CovarianceAccumulator(p))


def test_estimators_reject_mismatched_shapes_and_bad_level():
    delta = torch.ones(4, dtype=torch.float64)
    absent, present = _gaussian_accumulators(4, 30, 30, delta, seed=8)
    with pytest.raises(ValueError, match="absent has p = 4, expected p = 5"):
        snr_known_difference(torch.ones(5), absent)
    with pytest.raises(ValueError, match="present has p = 5"):
        snr_unknown_means(absent, CovarianceAccumulator(5))
    with pytest.raises(ValueError, match="CovarianceAccumulator"):
        snr_unknown_means(absent, torch.zeros(4, 4))
    for level in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="level"):
            snr_unknown_means(absent, present, level=level)
    with pytest.raises(ValueError, match="delta contains NaN"):
        snr_known_difference(torch.tensor([1.0, 1.0, float("nan"), 1.0]), absent)


def test_min_images_matches_the_estimators_thresholds():
    assert min_images("theoretical", 2048) == 0
    assert min_images("known_difference", 2048) == 2050
    assert min_images("unknown_means", 2048) == 2052
    assert min_images("known_difference_pooled", 2048) == 2050
    p = 5
    delta = torch.full((p,), 0.4, dtype=torch.float64)
    need = min_images("known_difference", p)
    snr_known_difference(delta, _gaussian_accumulators(p, need, 1, delta, seed=9)[0])
    with pytest.raises(ValueError):
        snr_known_difference(delta, _gaussian_accumulators(p, need - 1, 1, delta, seed=9)[0])
    need = min_images("known_difference_pooled", p)  # in all, over both classes
    snr_known_difference(delta, *_gaussian_accumulators(p, need - 1, 1, delta, seed=9))
    with pytest.raises(ValueError):
        snr_known_difference(delta, *_gaussian_accumulators(p, need - 2, 1, delta, seed=9))
    need = min_images("unknown_means", p)
    snr_unknown_means(*_gaussian_accumulators(p, need - 2, 2, delta, seed=9))
    with pytest.raises(ValueError):
        snr_unknown_means(*_gaussian_accumulators(p, need - 3, 2, delta, seed=9))
    with pytest.raises(ValueError, match="estimator must be one of"):
        min_images("hotelling", 3)
    with pytest.raises(ValueError, match="rank"):
        min_images("unknown_means", 0)


def test_result_fields_and_attrs():
    delta = torch.full((4,), 0.5, dtype=torch.float64)
    absent, present = _gaussian_accumulators(4, 200, 150, delta, seed=10)
    r = snr_known_difference(delta, absent, present, level=0.9)
    assert isinstance(r, SNRResult)
    assert (r.n_absent, r.n_present, r.level, r.estimator, r.p, r.rank) == (
        200, 150, 0.9, "known_difference", 4, 4
    )  # fmt: skip
    assert r.snr == pytest.approx(r.gamma * r.snr_biased, rel=1e-15)
    assert r.ci_low < r.snr < r.ci_high and r.auc_ci_low < r.auc < r.auc_ci_high
    attrs = r.attrs()
    assert "delta" not in attrs and "template" not in attrs and attrs["gamma"] == r.gamma
    assert set(attrs) == {
        "snr", "snr_biased", "snr2_unbiased", "ci_low", "ci_high", "level", "auc", "auc_ci_low",
        "auc_ci_high", "gamma", "rank", "rank_structural", "pinv", "pinv_threshold",
        "snr_infinite", "p", "n_absent", "n_present", "estimator", "ci_method",
        "ci_exact_low", "ci_exact_high", "se_ratio", "skewness_absent", "skewness_present",
        "kurtosis_absent", "kurtosis_present", "interval_sample",
    }  # fmt: skip
    assert (attrs["ci_exact_low"], attrs["ci_exact_high"]) == (r.ci_low, r.ci_high)
    assert attrs["ci_method"] == "exact" and attrs["interval_sample"] == 0
    u = snr_unknown_means(absent, present)
    assert "gamma" not in u.attrs() and u.gamma is None
    assert torch.equal(u.delta, mean_difference(absent, present))
    assert torch.allclose(u.delta, present.mean - absent.mean, rtol=0, atol=1e-15)
    assert u.snr == pytest.approx(math.sqrt(max(u.snr2_unbiased, 0.0)), rel=1e-15)


def test_pooled_covariance_about_adjusted_means_by_hand():
    # pooled S = scatter about v1 = (sum v1 + sum v2 - n delta)/N and v1 + delta, over N - 1
    g = torch.Generator().manual_seed(12)
    p, m, n = 3, 9, 6
    x1 = torch.randn(m, p, generator=g, dtype=torch.float64)
    x2 = torch.randn(n, p, generator=g, dtype=torch.float64) + 0.7
    delta = torch.tensor([0.5, 0.6, 0.9], dtype=torch.float64)
    v1 = (x1.sum(0) + x2.sum(0) - n * delta) / (m + n)
    r1, r2 = x1 - v1, x2 - v1 - delta
    s = (r1.T @ r1 + r2.T @ r2) / (m + n - 1)
    absent, present = CovarianceAccumulator(p).update(x1), CovarianceAccumulator(p).update(x2)
    result = snr_known_difference(delta, absent, present)
    t = float(delta @ torch.linalg.solve(s, delta))
    assert result.snr_biased == pytest.approx(math.sqrt(t), rel=1e-12)
    assert result.gamma == pytest.approx(gamma_unbiased(m + n - 1, p), rel=1e-15)


# --- constants and intervals ---------------------------------------------------------------------
def test_gamma2_reproduces_the_paper_with_one_class_count():
    assert round(gamma2(30000, 2048), 4) == 0.9653
    assert round(gamma2(60000, 2048), 4) == 0.9828
    for n_images, p in ((30000, 2048), (60, 10), (13, 10)):
        # Eq. 23 through betaln is good to ~1e-12 at N = 30,000; gamma_unbiased uses poch
        assert gamma2(n_images, p) == pytest.approx(gamma_unbiased(n_images - 1, p), rel=1e-10)
    # gamma(k, r) against Gamma functions directly where they do not overflow
    k, r = 40, 7
    direct = math.sqrt(2 / k) * math.gamma((k - r + 1) / 2) / math.gamma((k - r) / 2)
    assert gamma_unbiased(k, r) == pytest.approx(direct, rel=1e-13)
    with pytest.raises(ValueError, match="n_images >= 2050"):
        gamma2(2049, 2048)


@pytest.mark.parametrize(
    "t,k,r,level",
    [(2.3, 40, 6, 0.95), (0.04, 12, 10, 0.9), (9.0, 59999, 2048, 0.95), (1e-3, 5, 1, 0.5)],
)
def test_chi2_interval_closed_form_equals_root_finding(t, k, r, level):
    closed = chi2_interval(t, k, r, level)
    roots = chi2_interval_rootfind(t, k, r, level)
    assert closed[0] == pytest.approx(roots[0], rel=1e-9)
    assert closed[1] == pytest.approx(roots[1], rel=1e-9)


# the noncentral-F interval against mpmath references: tests/test_stats_ncf.py


def test_ncf_interval_survives_nan_in_the_far_tails(monkeypatch):
    from torchstereo.stats import intervals

    m = n = 4096
    observed = (1.309, 3.0, 40.0)  # T near the noise level to far above it, p = 2048
    expected = [ncf_interval(t, m, n, 2048) for t in observed]
    real = intervals.special.ncfdtr

    def nan_in_tails(d1, d2, lam, x):  # what Boost does below ~1e-150, made much wider here
        value = real(d1, d2, lam, x)
        return math.nan if value < 1e-12 or value > 1 - 1e-12 else value

    monkeypatch.setattr(intervals.special, "ncfdtr", nan_in_tails)
    for t, limits in zip(observed, expected, strict=True):
        assert ncf_interval(t, m, n, 2048) == pytest.approx(limits, rel=1e-9)


def test_auc_and_mafc():
    assert auc_from_snr(0.0) == 0.5
    assert auc_from_snr(2.0) == pytest.approx(sps.norm.cdf(2.0 / math.sqrt(2)), rel=1e-14)
    assert np.allclose(
        auc_from_snr(np.array([0.0, 1.0])), sps.norm.cdf(np.array([0.0, 1.0]) / 2**0.5)
    )
    auc = auc_from_snr(torch.tensor([1.5], dtype=torch.float64))
    assert isinstance(auc, torch.Tensor) and float(auc) == pytest.approx(sps.norm.cdf(1.5 / 2**0.5))
    for snr in (0.0, 0.7, 2.5, 6.0):
        assert mafc_percent_correct(snr, 2) == pytest.approx(auc_from_snr(snr), abs=1e-10)
    for m in (3, 4, 10):
        assert mafc_percent_correct(0.0, m) == pytest.approx(1.0 / m, abs=1e-10)
    assert mafc_percent_correct(1.0, 4) < mafc_percent_correct(1.0, 2)
    with pytest.raises(ValueError, match="m must be"):
        mafc_percent_correct(1.0, 1)


def test_mafc_against_simulation():
    g = torch.Generator().manual_seed(13)
    snr, m, trials = 1.3, 4, 200_000
    signal = torch.randn(trials, generator=g, dtype=torch.float64) + snr
    others = torch.randn(trials, m - 1, generator=g, dtype=torch.float64)
    frequency = float((signal > others.amax(1)).double().mean())
    pc = mafc_percent_correct(snr, m)
    assert abs(frequency - pc) <= 4 * math.sqrt(pc * (1 - pc) / trials)

"""The rank rule of the pseudo-inverse and the hard cases at its edges (docs/design.md, Statistics).

The structural rank is numpy's ``matrix_rank`` rule, eigenvalues above λmax·p·eps; the paper's
truncation is an explicit rule (``atol``, Matlab semantics, or ``rtol``). References are
computed here independently: NumPy for ranks and pseudo-inverses, mpmath for an ill-conditioned
solve.
"""

from __future__ import annotations

import math
import warnings

import mpmath
import numpy as np
import pytest
import torch

from torchstereo.config import ConfigError, EstimatorSpec, compose, instantiate_node
from torchstereo.stats import (
    CovarianceAccumulator,
    InfiniteSNRWarning,
    PinvRule,
    RankTruncationWarning,
    hotelling_form,
    min_images,
    snr_known_difference,
    snr_theoretical,
    snr_unknown_means,
)

EPS = np.finfo(np.float64).eps


def _orthogonal(p: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(p, p, generator=g, dtype=torch.float64))
    return q


def _from_spectrum(values, seed: int) -> torch.Tensor:
    u = _orthogonal(len(values), seed)
    k = u @ torch.diag(torch.as_tensor(values, dtype=torch.float64)) @ u.T
    return (k + k.T) / 2


def _accumulators(x1: torch.Tensor, x2: torch.Tensor):
    return CovarianceAccumulator(x1.shape[1]).update(x1), CovarianceAccumulator(x2.shape[1]).update(
        x2
    )


def _white(m: int, n: int, p: int, delta, seed: int):
    g = torch.Generator().manual_seed(seed)
    x1 = torch.randn(m, p, generator=g, dtype=torch.float64)
    x2 = torch.randn(n, p, generator=g, dtype=torch.float64) + torch.as_tensor(delta)
    return x1, x2


# --- the structural rank ------------------------------------------------------------------------
def _cases() -> dict[str, torch.Tensor]:
    c = _from_spectrum(np.linspace(0.5, 3.0, 10), seed=1)
    mix = torch.tensor([[1.0, 1.0, 0.0], [0.0, -2.0, 1.0]], dtype=torch.float64)  # 2 combos of 3
    base = _from_spectrum([3.0, 1.0, 0.2], seed=2)
    extended = torch.cat([torch.eye(3, dtype=torch.float64), mix], 0)  # p = 5, rank 3
    zero = torch.zeros(12, 12, dtype=torch.float64)
    zero[:10, :10] = c
    return {
        "full": c,
        "beta0": torch.cat([torch.cat([c, c], 1), torch.cat([c, c], 1)], 0),
        "dependent": extended @ base @ extended.T,
        "zero_pixels": zero,
        "cond1e10": _from_spectrum(np.logspace(0, -10, 16), seed=3),
        "cond1e13": _from_spectrum(np.logspace(0, -13, 16), seed=4),
    }


@pytest.mark.parametrize("name", list(_cases()))
def test_structural_rank_is_the_matrix_rank_rule(name):
    k = _cases()[name]
    delta = k @ torch.linspace(-1, 1, k.shape[0], dtype=torch.float64)  # in the range of K
    form = hotelling_form(delta, k)
    expected = int(np.linalg.matrix_rank(k.numpy()))  # σmax·p·eps, numpy's default
    assert form.rank_structural == form.rank == expected
    assert not form.infinite
    assert form.threshold == pytest.approx(float(np.linalg.eigvalsh(k.numpy())[-1]) * len(k) * EPS)
    # the same rule as torch.linalg.matrix_rank's default
    assert expected == int(torch.linalg.matrix_rank(k, hermitian=True))


def test_known_ranks_of_the_structural_cases():
    ranks = {name: hotelling_form(torch.ones(len(k)), k).rank for name, k in _cases().items()}
    assert ranks == {
        "full": 10, "beta0": 10, "dependent": 3, "zero_pixels": 10, "cond1e10": 16, "cond1e13": 16
    }  # fmt: skip


def _reference_form(delta: torch.Tensor, k: torch.Tensor, cut: float):
    """``(ΔᵀK⁺Δ, rank)`` keeping eigenvalues above ``cut``, by NumPy's eigh."""
    values, vectors = np.linalg.eigh(k.numpy())
    keep = values > cut
    projections = vectors[:, keep].T @ delta.numpy()
    return float(projections @ (projections / values[keep])), int(keep.sum())


def test_atol_is_matlab_pinv_and_rtol_is_relative():
    k = _from_spectrum([10.0, 3.0, 5e-4, 5e-5, 1e-6], seed=5)
    delta = torch.tensor([0.3, -1.0, 0.7, 0.2, 1.1], dtype=torch.float64)
    for rule, cut in ((PinvRule(atol=1e-4), 1e-4), (PinvRule(rtol=1e-4), 1e-3), (PinvRule(), 0)):
        form = hotelling_form(delta, k, pinv=rule)
        t, rank = _reference_form(delta, k, max(cut, 10.0 * 5 * EPS))
        assert (form.rank, form.rank_structural) == (rank, 5)
        assert form.t == pytest.approx(t, rel=1e-9)
    assert hotelling_form(delta, k, atol=1e-4).rank == 3  # Matlab: keeps 10, 3, 5e-4
    assert hotelling_form(delta, k, rtol=1e-4).rank == 2  # cut at 1e-3
    # atol is absolute: scaling the data changes what it keeps; the structural rule does not
    scaled = 1e4 * k
    assert hotelling_form(100 * delta, scaled, atol=1e-4).rank == 5
    structural = hotelling_form(100 * delta, scaled)
    assert structural.t == pytest.approx(hotelling_form(delta, k).t, rel=1e-8)
    # a rule never keeps round-off: a tiny atol still cuts at the structural threshold
    c = _cases()["beta0"]
    assert hotelling_form(torch.ones(20), c, atol=1e-300).rank == 10


def test_pinv_rule_values_and_names():
    assert str(PinvRule()) == "structural" and not PinvRule().truncates
    assert str(PinvRule(atol=1e-4)) == "atol=0.0001" and PinvRule(atol=1e-4).truncates
    assert str(PinvRule(rtol=1e-6, atol=0.5)) == "atol=0.5,rtol=1e-06"
    for bad in ({"atol": 0.0}, {"atol": -1.0}, {"atol": math.inf}, {"rtol": 1.0}, {"rtol": 0}):
        with pytest.raises(ValueError, match="atol|rtol"):
            PinvRule(**bad)
    with pytest.raises(ValueError, match="rtol given twice"):
        hotelling_form(torch.ones(2), torch.eye(2), pinv=PinvRule(rtol=1e-3), rtol=1e-4)
    with pytest.raises(ValueError, match="keys atol and rtol"):
        hotelling_form(torch.ones(2), torch.eye(2), pinv={"tol": 1.0})


def test_condition_number_1e10_against_mpmath():
    p = 24
    k = _from_spectrum(np.logspace(0, -10, p), seed=6)
    delta = torch.randn(p, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    with mpmath.workdps(60):  # the float64 matrix as given, solved exactly
        km = mpmath.matrix(k.tolist())
        dm = mpmath.matrix(delta.tolist())
        reference = float((dm.T * mpmath.lu_solve(km, dm))[0])
    form = hotelling_form(delta, k)
    assert form.rank == p
    assert form.t == pytest.approx(reference, rel=1e-4)  # κ·eps = 2e-6
    # the paper's relative cut would drop the six smallest directions and most of T
    assert hotelling_form(delta, k, rtol=1e-4).t < 0.5 * reference
    assert snr_theoretical(delta, k).snr == pytest.approx(math.sqrt(reference), rel=1e-4)


@pytest.mark.parametrize("estimator", ["known_difference", "pooled", "unknown_means"])
def test_estimates_are_invariant_under_an_ill_conditioned_map(estimator):
    # Hotelling SNR is invariant under an invertible linear map of the data; a map of
    # condition number 1e5 makes the covariance's 1e10
    p, m, n = 8, 60, 50
    delta = torch.linspace(0.2, 0.6, p, dtype=torch.float64)
    x1, x2 = _white(m, n, p, delta, seed=8)
    a = _orthogonal(p, 9) @ torch.diag(torch.logspace(0, -5, p, dtype=torch.float64))
    plain, mapped = _accumulators(x1, x2), _accumulators(x1 @ a.T, x2 @ a.T)
    if estimator == "known_difference":
        one, two = snr_known_difference(delta, plain[0]), snr_known_difference(a @ delta, mapped[0])
    elif estimator == "pooled":
        one, two = snr_known_difference(delta, *plain), snr_known_difference(a @ delta, *mapped)
    else:
        one, two = snr_unknown_means(*plain), snr_unknown_means(*mapped)
    assert two.rank == two.rank_structural == p
    for name in ("snr", "snr_biased", "snr2_unbiased", "ci_low", "ci_high"):
        assert getattr(two, name) == pytest.approx(getattr(one, name), rel=1e-5), name


# --- too few images for the structural rank -------------------------------------------------------
def test_truncation_does_not_lower_the_minimum_image_count():
    # p = 64, N = 66 < p + 4: the structural rank 64 refuses, whatever the pinv rule cuts
    p = 64
    for seed in range(12):
        x1, x2 = _white(33, 33, p, torch.zeros(p), seed=seed)
        absent, present = _accumulators(x1, x2)
        for rule in (PinvRule(), PinvRule(atol=1e-4), PinvRule(rtol=1e-2)):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RankTruncationWarning)
                with pytest.raises(ValueError, match=r"structural rank.*rank \+ 4 = 68"):
                    snr_unknown_means(absent, present, pinv=rule)
                # signal-absent images alone: 33 images give a covariance of rank 32
                with pytest.raises(ValueError, match=r"structural rank.*rank \+ 2 = 34"):
                    snr_known_difference(torch.zeros(p), absent, pinv=rule)
    assert min_images("unknown_means", p) == 68


def test_sample_limited_rank_is_refused():
    # N − 2 < p: the sample covariance has rank N − 2 < p, so k − r <= 0
    p = 10
    x1, x2 = _white(4, 4, p, torch.zeros(p), seed=10)
    absent, present = _accumulators(x1, x2)
    with pytest.raises(ValueError, match="structural rank 6"):
        snr_unknown_means(absent, present)
    with pytest.raises(ValueError, match="structural rank 3"):
        snr_known_difference(torch.ones(p), absent)


def test_a_truncating_rule_warns_with_few_images_per_pixel():
    p = 16
    delta = torch.full((p,), 0.3, dtype=torch.float64)
    x1, x2 = _white(15, 15, p, delta, seed=11)  # (N − 2)/p = 1.75
    absent, present = _accumulators(x1, x2)
    with pytest.warns(RankTruncationWarning, match=r"keeps \d+ of the 16 structural"):
        r = snr_unknown_means(absent, present, rtol=0.1)
    assert r.rank < r.rank_structural == p and r.pinv == "rtol=0.1"
    with pytest.warns(RankTruncationWarning):
        snr_known_difference(delta, absent, present, rtol=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        snr_unknown_means(absent, present)  # the structural rule: no warning
        x1, x2 = _white(200, 200, p, delta, seed=12)  # (N − 2)/p ≈ 25: truncation allowed
        r = snr_unknown_means(*_accumulators(x1, x2), rtol=0.9)
        assert r.rank < p
        snr_theoretical(delta, torch.diag(torch.logspace(0, -3, p)), atol=1e-2)  # nothing sampled


# --- Δ on pixels that never vary ----------------------------------------------------------------
def test_theoretical_snr_is_infinite_with_signal_on_zero_variance_pixels():
    k = _cases()["zero_pixels"]  # pixels 10, 11 have no variance
    d = torch.linspace(0.1, 1.0, 12, dtype=torch.float64)
    finite = d.clone()
    finite[10:] = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = snr_theoretical(finite, k)
    assert not r.snr_infinite and r.rank == 10
    assert r.snr == pytest.approx(snr_theoretical(finite[:10], k[:10, :10]).snr, rel=1e-12)
    with pytest.warns(InfiniteSNRWarning, match="infinite"):
        r = snr_theoretical(d, k)
    assert r.snr_infinite and r.snr == r.snr_biased == r.ci_low == r.ci_high == math.inf
    assert r.auc == 1.0 and r.attrs()["snr_infinite"] is True
    # a dependent pixel whose Δ breaks the dependence is the same case
    k = _cases()["dependent"]
    inside = k @ torch.ones(5, dtype=torch.float64)
    with pytest.warns(InfiniteSNRWarning):
        assert snr_theoretical(inside + 1e-2 * torch.eye(5)[4], k).snr == math.inf
    # a Δ rendered in float32 lies outside the range by its round-off only: finite
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = snr_theoretical((inside * 1.7).float().double(), k)
    assert not r.snr_infinite and math.isfinite(r.snr)


@pytest.mark.parametrize("estimator", ["known_difference", "pooled", "unknown_means"])
def test_sampled_snr_is_infinite_with_signal_on_constant_pixels(estimator):
    p, m, n = 6, 40, 40
    delta = torch.tensor([0.3, 0.2, 0.1, 0.4, 0.0, 0.5], dtype=torch.float64)
    x1, x2 = _white(m, n, p, delta, seed=13)
    x1[:, 4:], x2[:, 4:] = 128.0, 128.0 + delta[4:]  # pixels 4, 5 never vary; Δ₅ ≠ 0
    absent, present = _accumulators(x1.float(), x2.float())
    with pytest.warns(InfiniteSNRWarning):
        if estimator == "unknown_means":
            r = snr_unknown_means(absent, present)
        else:
            r = snr_known_difference(delta, absent, present if estimator == "pooled" else None)
    assert (r.rank_structural, r.snr_infinite) == (4, True)
    assert r.snr == r.snr2_unbiased == r.ci_low == r.ci_high == math.inf
    # without signal there, the SNR is that of the varying pixels
    x2[:, 5] = 128.0
    delta[5] = 0.0
    absent, present = _accumulators(x1.float(), x2.float())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = snr_unknown_means(absent, present)
    assert r.rank_structural == 4 and math.isfinite(r.snr) and not r.snr_infinite


# --- what the result records ------------------------------------------------------------------
def test_results_record_the_rule_and_both_ranks():
    p = 8
    delta = torch.full((p,), 0.4, dtype=torch.float64)
    x1, x2 = _white(400, 400, p, delta, seed=14)
    absent, present = _accumulators(x1, x2)
    attrs = snr_unknown_means(absent, present).attrs()
    assert (attrs["pinv"], attrs["rank"], attrs["rank_structural"]) == ("structural", p, p)
    assert attrs["snr_infinite"] is False and 0 < attrs["pinv_threshold"] < 1e-12
    attrs = snr_known_difference(delta, absent, atol=0.99).attrs()
    assert attrs["pinv"] == "atol=0.99" and attrs["rank"] < attrs["rank_structural"] == p
    assert attrs["pinv_threshold"] == 0.99


def test_estimator_spec_pinv_from_the_config():
    spec = instantiate_node(compose(["estimator.pinv.atol=1e-4"]).estimator)
    assert spec.pinv == PinvRule(atol=1e-4) and spec.rtol is None
    cfg = compose(["estimator=known_difference", "estimator.pinv.rtol=1e-6"])
    spec = instantiate_node(cfg.estimator)
    assert spec.pinv == PinvRule(rtol=1e-6) and spec.rtol == 1e-6
    default = instantiate_node(compose([]).estimator)
    assert default.pinv == PinvRule() and str(default.pinv) == "structural"
    assert EstimatorSpec(rtol=1e-4).pinv == PinvRule(rtol=1e-4)  # the older spelling
    assert EstimatorSpec(pinv={"atol": 1e-4}).pinv.atol == 1e-4
    with pytest.raises(ConfigError, match="estimator.pinv"):
        EstimatorSpec(pinv={"atol": -1.0})
    with pytest.raises(ConfigError, match="estimator.pinv"):
        EstimatorSpec(pinv={"rtol": 1e-3}, rtol=1e-4)

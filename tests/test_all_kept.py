"""Every eigenvalue kept, shown without the eigenvalues (torchstereo.stats.hotelling).

From p = ALL_KEPT_PROOF_P on, a CPU covariance is shown to keep every eigenvalue by a shifted
Cholesky factorisation, and the cut it reports comes from λmax by Lanczos iteration. These
tests build matrices whose eigenvalues they know, and check the result against the same
Hotelling form with the shortcut switched off (the eigenvalues decide): the same rank, the
same T and template bit for bit where both solve by Cholesky, and the cut to round-off.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

import torchstereo.stats.hotelling as hotelling
from torchstereo.stats.hotelling import EPS, hotelling_form

P = 520  # above ALL_KEPT_PROOF_P and BESIDE_P


def _with_spectrum(eigenvalues, seed: int = 0) -> torch.Tensor:
    """``Q diag(λ) Qᵀ`` for a random orthogonal Q, exactly symmetric."""
    p = len(eigenvalues)
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(p, p, dtype=torch.float64, generator=g))
    k = q @ torch.diag(torch.as_tensor(eigenvalues, dtype=torch.float64)) @ q.T
    return (k + k.T) / 2


def _spectrum(bottom: float, top: float = 1.0, p: int = P) -> np.ndarray:
    return np.geomspace(bottom, top, p)


def _forms(monkeypatch, delta, k, **rule):
    """(form with the shortcut, form with the eigenvalues deciding, whether it was shown)."""
    shown = []
    proof = hotelling._cut_if_all_kept

    def watched(*args):
        result = proof(*args)
        shown.append(result is not None)
        return result

    monkeypatch.setattr(hotelling, "_cut_if_all_kept", watched)
    fast = hotelling_form(delta, k, **rule)
    monkeypatch.setattr(hotelling, "ALL_KEPT_PROOF_P", 10**9)
    reference = hotelling_form(delta, k, **rule)
    monkeypatch.setattr(hotelling, "ALL_KEPT_PROOF_P", P)
    return fast, reference, bool(shown and shown[-1])


def _assert_same(fast, reference):
    assert fast.rank == reference.rank and fast.rank_structural == reference.rank_structural
    assert fast.threshold == pytest.approx(reference.threshold, rel=1e-13)
    assert fast.t == pytest.approx(reference.t, rel=1e-12)
    assert fast.infinite == reference.infinite


@pytest.mark.parametrize(
    "eigenvalues",
    [
        _spectrum(1e-3),
        np.r_[np.linspace(1.0, 4.0, P - 3), [4.0, 4.0, 4.0]],  # the top three times
        np.r_[np.linspace(0.1, 1.0, P - 1), [50.0]],  # one well-separated top
        np.r_[np.linspace(1.0, 3.9, P - 2), [4.0, 4.0 - 4e-12]],  # a pair closer than 1e-12
    ],
    ids=["geometric", "repeated-top", "separated-top", "near-pair"],
)
def test_the_largest_eigenvalue_is_the_known_one_to_round_off(eigenvalues):
    k = _with_spectrum(eigenvalues, seed=1)
    with hotelling.one_thread():
        top = hotelling._largest_eigenvalue(k)
        again = hotelling._largest_eigenvalue(k)
    assert top == again  # a fixed start: the same bits every time
    # k holds round-off of about √p·eps·λmax in each direction (the product Q diag Qᵀ)
    assert abs(top - eigenvalues.max()) <= 64 * EPS * eigenvalues.max()


def test_a_top_too_clustered_to_converge_is_left_to_the_eigenvalues(monkeypatch):
    """Eigenvalues 4 − x³ on a regular grid: the top ones lie within 1e-8 of each other, and
    ARPACK does not resolve them within its restarts; the eigenvalues decide. (A truncating
    rule, so that the matrix decided on is this one, not its correlation-scaled form.)"""
    k = _with_spectrum(4.0 - np.linspace(0.0, 1.0, P) ** 3, seed=1)
    with hotelling.one_thread():
        assert hotelling._largest_eigenvalue(k) is None
    delta = torch.linspace(-1.0, 1.0, P, dtype=torch.float64)
    fast, reference, shown = _forms(monkeypatch, delta, k, atol=1e-3)
    assert not shown
    _assert_same(fast, reference)


def test_a_stopped_lanczos_iteration_does_no_product():
    k = _with_spectrum(_spectrum(1e-2), seed=2)
    stop = threading.Event()
    stop.set()
    assert hotelling._largest_eigenvalue(k, stop) is None


@pytest.mark.parametrize("bottom", [1e-2, 1e-9], ids=["well-conditioned", "condition-1e9"])
def test_a_full_rank_matrix_is_shown_and_gives_the_eigenvalues_result(monkeypatch, bottom):
    k = _with_spectrum(_spectrum(bottom), seed=3)
    delta = torch.linspace(-1.0, 2.0, P, dtype=torch.float64)
    fast, reference, shown = _forms(monkeypatch, delta, k)
    assert shown
    assert fast.rank == P
    _assert_same(fast, reference)
    assert fast.t == reference.t and torch.equal(fast.template, reference.template)


@pytest.mark.parametrize("times_cut", [0.25, 2.0, 50.0, 1e4])
def test_near_the_cut_the_decision_is_the_eigenvalues(monkeypatch, times_cut):
    """A smallest eigenvalue at a few times the structural cut λmax·p·eps: inside the room
    left for round-off the shortcut declines and the eigenvalues decide; far above it, it
    shows what they show. Either way the result is theirs. The cut is that of the scaled
    matrix (unit diagonal), so the spectrum is built on one."""
    eigenvalues = _spectrum(1e-3)
    k = _with_spectrum(eigenvalues, seed=4)
    d = k.diagonal().rsqrt()
    correlation = d[:, None] * k * d[None, :]
    top = float(torch.linalg.eigvalsh(correlation)[-1])
    cut = top * P * EPS
    values, vectors = torch.linalg.eigh(correlation)
    values[0] = times_cut * cut
    k = vectors @ torch.diag(values) @ vectors.T
    k = (k + k.T) / 2
    delta = k[:, 1] + k[:, 2]  # inside the range
    fast, reference, shown = _forms(monkeypatch, delta, k)
    _assert_same(fast, reference)
    if times_cut >= 50.0:
        assert shown and fast.rank == P
    if times_cut <= 2.0:
        assert not shown


def test_an_exactly_deficient_matrix_or_a_pixel_that_never_varies_is_left_to_the_eigenvalues(
    monkeypatch,
):
    x = torch.randn(P + 20, P - 10, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    x = torch.cat([x, x[:, :10]], dim=1)  # ten pixels repeat others: rank P - 10
    k = x.T @ x / (P + 20)
    delta = k[:, 0] - k[:, 3]
    fast, reference, shown = _forms(monkeypatch, delta, k)
    assert not shown and fast.rank == reference.rank == P - 10
    _assert_same(fast, reference)
    k = _with_spectrum(_spectrum(1e-2), seed=6)
    k[7, :] = 0.0
    k[:, 7] = 0.0
    delta = torch.ones(P, dtype=torch.float64)
    delta[7] = 0.0
    fast, reference, shown = _forms(monkeypatch, delta, k)
    assert not shown and fast.rank == reference.rank == P - 1
    _assert_same(fast, reference)


@pytest.mark.parametrize("atol, all_kept", [(1e-8, True), (1e-4, False)])
def test_a_truncating_rule_is_shown_only_where_it_keeps_everything(monkeypatch, atol, all_kept):
    k = _with_spectrum(_spectrum(1e-6, 2.0), seed=7)
    delta = torch.linspace(0.0, 1.0, P, dtype=torch.float64)
    fast, reference, shown = _forms(monkeypatch, delta, k, atol=atol)
    assert shown == all_kept
    assert (fast.rank == P) == all_kept
    _assert_same(fast, reference)
    if all_kept:
        assert fast.threshold == atol


def test_a_matrix_that_is_not_positive_semi_definite_is_still_refused():
    eigenvalues = _spectrum(1e-2)
    eigenvalues[0] = -1e-3
    k = _with_spectrum(eigenvalues, seed=8)
    with pytest.raises(ValueError, match="not positive semi-definite"):
        hotelling_form(torch.ones(P, dtype=torch.float64), k, atol=1e-6)


def test_a_sample_covariance_with_barely_more_images_than_pixels_is_shown(monkeypatch):
    """N − 2 = p + 2: the smallest eigenvalues are about (1 − √(p/(N−2)))² ≈ 2e-5 of the
    variance, far above the cut (about 1e-13), so every direction is kept."""
    g = torch.Generator().manual_seed(9)
    x = torch.randn(P + 2, P, dtype=torch.float64, generator=g)
    x -= x.mean(0)
    k = x.T @ x / (P + 1)
    delta = torch.full((P,), 0.05, dtype=torch.float64)
    fast, reference, shown = _forms(monkeypatch, delta, k)
    assert shown and fast.rank == P
    _assert_same(fast, reference)
    assert torch.equal(fast.template, reference.template)

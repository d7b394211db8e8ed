"""The one-thread paths of small CPU work give the values their definitions give.

The channel projection, the small scatter update and the mirrored scatter run on one CPU
thread in blocks (torchstereo.stats.threads); each is checked here against a reference this
test computes another way, and the thread count is checked to come back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchstereo.channels import Channelizer, channelizer
from torchstereo.stats import CovarianceAccumulator
from torchstereo.stats.hotelling import as_covariance
from torchstereo.stats.moments import MIRROR_BLOCK, symmetric_from_upper
from torchstereo.stats.threads import one_thread


def test_one_thread_restores_the_count_also_after_an_error():
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError), one_thread():
        assert torch.get_num_threads() == 1
        with one_thread():  # nested: still one, and the outer count comes back
            assert torch.get_num_threads() == 1
        raise RuntimeError("stop")
    assert torch.get_num_threads() == before
    with one_thread(enabled=False):
        assert torch.get_num_threads() == before


@pytest.mark.parametrize("p", [1, 5, MIRROR_BLOCK - 1, MIRROR_BLOCK, MIRROR_BLOCK + 3, 600])
def test_symmetric_from_upper_mirrors_entry_by_entry(p):
    m = torch.randn(p, p, dtype=torch.float64, generator=torch.Generator().manual_seed(p))
    got = symmetric_from_upper(m).numpy()
    a = m.numpy()
    i, j = np.indices((p, p))
    want = np.where(i <= j, a, a.T)  # element (i, j) is m[min, max]
    assert np.array_equal(got, want)
    assert np.array_equal(got, got.T)
    mirrored = m.clone()
    assert symmetric_from_upper(mirrored, in_place=True) is mirrored
    assert np.array_equal(mirrored.numpy(), want)


def test_projection_in_blocks_equals_exact_sums(monkeypatch):
    # blocks of 3 rows of 16 pixels: several blocks, a short last one, float32 rows upcast
    monkeypatch.setattr(channelizer, "PROJECT_BLOCK", 3 * 16)
    g = torch.Generator().manual_seed(0)
    channels = torch.randn(4, 4, 4, dtype=torch.float64, generator=g)
    images = torch.randn(5, 2, 4, 4, generator=g)  # per-view channels: 10 rows
    got = Channelizer(channels=channels)(images)
    u = channels.reshape(4, 16).numpy()
    x = images.reshape(5, 2, 16).double().numpy()
    for b in range(5):
        for v in range(2):
            for c in range(4):
                exact = math.fsum(float(x[b, v, k]) * float(u[c, k]) for k in range(16))
                assert abs(float(got[b, v * 4 + c]) - exact) <= 1e-13 * (1 + abs(exact))
    assert got.dtype == torch.float64


def test_small_scatter_on_one_thread_matches_the_two_pass_covariance():
    g = torch.Generator().manual_seed(1)
    x = 3.0 + torch.randn(700, 6, dtype=torch.float64, generator=g)
    acc = CovarianceAccumulator(6, chunk_rows=128)
    before = torch.get_num_threads()
    for start in range(0, 700, 250):
        acc.update(x[start : start + 250])
    assert torch.get_num_threads() == before
    centred = x.numpy() - x.numpy().mean(axis=0)
    want = centred.T @ centred / 699
    assert np.allclose(acc.covariance.numpy(), want, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("where", [(0, 299), (299, 0), (130, 129), (5, 6)])
def test_as_covariance_finds_an_asymmetry_in_any_block(where):
    k = torch.eye(300, dtype=torch.float64)
    as_covariance(k, 300)  # symmetric: accepted
    k[where] = 1e-6  # above 1e-8 · max|K| = 1e-8
    with pytest.raises(ValueError, match="must be symmetric; max \\|K - Kᵀ\\| = 1e-06"):
        as_covariance(k, 300)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_as_covariance_refuses_non_finite_values(bad):
    k = torch.eye(4, dtype=torch.float64)
    k[2, 1] = bad
    with pytest.raises(ValueError, match="NaN or infinite"):
        as_covariance(k, 4)
    with pytest.raises(ValueError, match="NaN or infinite"):
        as_covariance(k, 4, check_symmetry=False)  # only the symmetry is vouched for


def test_a_matrix_vouched_symmetric_skips_only_the_symmetry_check():
    from torchstereo.stats import hotelling_form

    lopsided = torch.eye(3, dtype=torch.float64)
    lopsided[0, 2] = 0.5
    with pytest.raises(ValueError, match="must be symmetric"):
        as_covariance(lopsided, 3)
    assert torch.equal(as_covariance(lopsided, 3, check_symmetry=False), lopsided)
    k = _spd(40, 4)
    delta = k[:, 0]
    checked, vouched = (hotelling_form(delta, k, assume_symmetric=a) for a in (False, True))
    assert checked.t == vouched.t and torch.equal(checked.template, vouched.template)


def _spd(p: int, seed: int, *, deficient: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(p + 8, p - deficient, dtype=torch.float64, generator=g)
    if deficient:  # the last columns repeat the first: exactly rank p - deficient
        x = torch.cat([x, x[:, :deficient]], dim=1)
    return x.T @ x / (p + 8)


def test_a_factor_computed_beside_is_the_one_computed_where_it_is_needed():
    """Started on a second thread, the factor is bit for bit the one-thread factor; a matrix
    that is not positive definite reports its failure through ``info`` in both, and an error
    raised there is raised where the value is asked for."""
    from torchstereo.stats.threads import Beside

    if torch.get_num_threads() < 2:
        pytest.skip("a second thread needs a process allowed two")
    k = _spd(520, 1)
    with one_thread():
        beside = Beside(lambda: tuple(torch.linalg.cholesky_ex(k)))
        assert beside.started  # it did start on the second thread
        factor, info = beside.result()
        direct, direct_info = torch.linalg.cholesky_ex(k)
    assert int(info) == int(direct_info) == 0 and torch.equal(factor, direct)
    indefinite = k - 2.0 * torch.eye(520, dtype=torch.float64) * float(k.diagonal().max())
    with one_thread():
        assert int(Beside(lambda: torch.linalg.cholesky_ex(indefinite)).result()[1]) > 0
    calls = []

    def failing():
        calls.append(1)
        raise ArithmeticError("here")

    with one_thread(), pytest.raises(ArithmeticError, match="here"):
        Beside(failing).result()
    assert len(calls) == 2  # there, then again here
    with one_thread():  # not asked to start: computed where it is needed
        assert not Beside(lambda: 1, start=False).started
    # a caller on two threads keeps both cores busy itself; one limited to one keeps to one
    assert not Beside(lambda: 1).started
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with one_thread():
            assert not Beside(lambda: 1).started
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("deficient", [0, 7], ids=["full-rank", "rank-deficient"])
def test_the_hotelling_form_is_the_same_with_and_without_a_second_thread(monkeypatch, deficient):
    import torchstereo.stats.hotelling as hotelling

    k = _spd(530, 2, deficient=deficient)
    delta = k[:, 0] + 0.5 * k[:, 1]  # inside the range of K
    beside = hotelling.hotelling_form(delta, k)
    monkeypatch.setattr(hotelling, "BESIDE_P", 10**9)
    after = hotelling.hotelling_form(delta, k)
    assert beside.rank == after.rank == 530 - deficient
    assert beside.t == after.t and torch.equal(beside.template, after.template)
    assert beside.threshold == after.threshold


def test_the_pooled_scatter_mirrors_once_and_gives_the_two_scatters_summed():
    g = torch.Generator().manual_seed(5)
    a, b = CovarianceAccumulator(300), CovarianceAccumulator(300)
    rows = {"a": [], "b": []}
    for _ in range(3):
        x = torch.randn(50, 300, generator=g, dtype=torch.float64)
        y = torch.randn(40, 300, generator=g, dtype=torch.float64) + 1.0
        a.update(x), b.update(y)
        rows["a"].append(x.numpy()), rows["b"].append(y.numpy())
    summed = a.scatter_plus(b)
    assert torch.equal(summed, a.scatter + b.scatter)  # entry by entry, the same bits
    reference = sum(
        (c - c.mean(0)).T @ (c - c.mean(0)) for c in (np.concatenate(rows[k]) for k in "ab")
    )
    np.testing.assert_allclose(summed.numpy(), reference, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("p", [3, MIRROR_BLOCK, MIRROR_BLOCK + 5, 2 * MIRROR_BLOCK + 17])
def test_the_scatter_form_from_the_upper_triangle_is_the_sum_of_squared_projections(p):
    """wᵀ M w equals Σ_k (wᵀ(x_k − x̄))² over the images, summed exactly (math.fsum)."""
    g = torch.Generator().manual_seed(p)
    x = 3.0 + torch.randn(2 * p + 7, p, dtype=torch.float64, generator=g)
    acc = CovarianceAccumulator(p)
    for part in x.split(p // 2 + 1):
        acc.update(part)
    w = torch.randn(p, dtype=torch.float64, generator=g)
    rows = (x - x.mean(0)).numpy() @ w.numpy()
    exact = math.fsum(float(v) ** 2 for v in rows)
    assert acc.scatter_form(w) == pytest.approx(exact, rel=1e-12)
    with pytest.raises(ValueError, match="w must have shape"):
        acc.scatter_form(torch.ones(p + 1, dtype=torch.float64))


def test_the_centred_dot_in_row_blocks_is_each_row_less_the_mean_summed_exactly(monkeypatch):
    """(x_k − x̄)ᵀw for rows far from zero (offset 1e6), against math.fsum of the exact
    products; blocks of 3 rows, with a short last block."""
    from torchstereo.stats import moments

    monkeypatch.setattr(moments, "CENTRE_BLOCK_ROWS", 3)
    g = torch.Generator().manual_seed(11)
    x = (1e6 + torch.randn(40, 7, dtype=torch.float64, generator=g)).float()
    acc = CovarianceAccumulator(7).update(x)
    w = torch.randn(7, dtype=torch.float64, generator=g)
    rows = x.double().numpy()
    mean = [math.fsum(rows[:, j]) / len(rows) for j in range(7)]
    got = acc.centred_dot(x[:11], w)
    for k in range(11):
        exact = math.fsum((float(rows[k, j]) - mean[j]) * float(w[j]) for j in range(7))
        assert abs(float(got[k]) - exact) <= 1e-9 * (1.0 + abs(exact))
    torch.testing.assert_close(got, acc.centre(x[:11]) @ w, rtol=1e-13, atol=1e-13)


def test_import_beside_imports_on_a_second_thread_and_leaves_errors_to_the_caller():
    import sys

    from torchstereo.stats.threads import import_beside

    sys.modules.pop("colorsys", None)
    pending = import_beside("colorsys")
    assert pending._thread is not None
    pending.join()
    assert "colorsys" in sys.modules
    assert import_beside("colorsys")._thread is None  # already there: no thread
    import_beside("torchstereo_no_such_module").join()  # no error here: the caller's import
    with pytest.raises(ModuleNotFoundError):
        __import__("torchstereo_no_such_module")


@pytest.mark.parametrize("rows", [8, 9, 23])  # blocks of 3 rows: even, uneven and a short last
def test_the_projection_shared_between_threads_is_the_one_thread_projection(monkeypatch, rows):
    monkeypatch.setattr(channelizer, "PROJECT_BLOCK", 3 * 64)
    g = torch.Generator().manual_seed(rows)
    channels = torch.randn(5, 64, dtype=torch.float64, generator=g)
    block_rows = torch.randn(rows, 64, generator=g)
    shared = channelizer._project(block_rows, channels)
    monkeypatch.setattr(channelizer, "PARALLEL_BLOCKS", 10**9)
    alone = channelizer._project(block_rows, channels)
    assert torch.equal(shared, alone)
    reference = block_rows.double().numpy() @ channels.numpy().T
    np.testing.assert_allclose(shared.numpy(), reference, rtol=1e-12, atol=1e-12)


def test_a_split_inside_a_split_runs_in_its_worker_instead_of_waiting_for_the_lock():
    import threading

    from torchstereo.volumes._parallel import parallel_chunks, volume_threads

    def inner(lo, hi):
        with volume_threads():  # what a stage that splits its own work does
            return sum(parallel_chunks(lambda a, b: b - a, 8, min_per_worker=1))

    done = []

    def outer():
        with volume_threads():
            done.append(parallel_chunks(inner, 8, min_per_worker=1))

    thread = threading.Thread(target=outer, daemon=True)
    thread.start()
    thread.join(timeout=30)
    assert not thread.is_alive(), "the nested split waited for the outer split's lock"
    assert sum(done[0]) == 8 * len(done[0])

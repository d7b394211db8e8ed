"""Streaming moments: Chan updates against two-pass float64 moments, merges, checkpoints."""

from __future__ import annotations

import doctest
import importlib
import itertools

import numpy as np
import pytest
import torch

from torchstereo.stats import CovarianceAccumulator, batch_moments, merge_moments
from torchstereo.stats import moments as moments_module


def _relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


def _display_data(n: int, p: int, seed: int) -> torch.Tensor:
    """float32 images in the paper's display units N(128, 32), with correlated pixels."""
    g = torch.Generator().manual_seed(seed)
    mix = torch.randn(p, p, generator=g) / p**0.5 + torch.eye(p)
    return (128.0 + 32.0 * torch.randn(n, p, generator=g) @ mix).to(torch.float32)


def _accumulate(x: torch.Tensor, sizes, **kwargs) -> CovarianceAccumulator:
    acc = CovarianceAccumulator(x.shape[1], **kwargs)
    for chunk in x.split(list(sizes)):
        acc.update(chunk)
    return acc


@pytest.mark.parametrize("p", [7, 600, 1100])
def test_accumulator_matches_two_pass_torch_cov(p):
    # p = 600 and 1100 exercise one and several upper-triangular panels (512 wide)
    x = _display_data(3000, p, seed=p)
    acc = _accumulate(x, [1000, 1, 999, 1000], chunk_rows=384)
    reference = torch.cov(x.to(torch.float64).T)
    assert acc.n == 3000
    assert _relative(acc.covariance, reference) <= 1e-10
    assert _relative(acc.mean, x.to(torch.float64).mean(0)) <= 1e-13
    assert acc.covariance.dtype == torch.float64
    assert torch.equal(acc.scatter, acc.scatter.T)


def test_batch_splits_and_merge_orders_agree():
    p = 530
    x = _display_data(2400, p, seed=3)
    reference = _accumulate(x, [2400]).scatter
    for sizes in ([1200, 1200], [1, 2399], [700, 5, 1695], [100] * 24):
        assert _relative(_accumulate(x, sizes, chunk_rows=256).scatter, reference) <= 1e-12
    parts = [_accumulate(chunk, [len(chunk)]) for chunk in x.split([500, 900, 1, 999])]
    for order in itertools.permutations(range(4)):
        merged = CovarianceAccumulator(p)
        for i in order:
            merged.merge(parts[i])
        assert merged.n == 2400
        assert _relative(merged.scatter, reference) <= 1e-12
        assert _relative(merged.mean, x.to(torch.float64).mean(0)) <= 1e-12
    tree = parts[0].clone().merge(parts[1]).merge(parts[2].clone().merge(parts[3]))
    assert _relative(tree.scatter, reference) <= 1e-12


def test_fast_kernel_matches_pure_reference_functions():
    x = _display_data(900, 20, seed=5)
    pieces = x.split([300, 250, 350])
    reference = batch_moments(pieces[0])
    for piece in pieces[1:]:
        reference = merge_moments(reference, batch_moments(piece))
    acc = _accumulate(x, [300, 250, 350], chunk_rows=64)
    assert acc.n == reference.n
    assert _relative(acc.scatter, reference.scatter) <= 1e-13
    assert _relative(acc.mean, reference.mean) <= 1e-14


def test_merge_formula_by_hand():
    a = batch_moments(torch.tensor([[0.0], [2.0]]))  # mean 1, scatter 2
    b = batch_moments(torch.tensor([[4.0], [6.0], [8.0]]))  # mean 6, scatter 8
    m = merge_moments(a, b)
    assert m.n == 5 and m.mean.item() == pytest.approx(4.0)
    assert m.scatter.item() == pytest.approx(40.0)  # Σ(x − 4)² over 0, 2, 4, 6, 8


def test_input_dtypes_are_upcast_to_float64():
    g = torch.Generator().manual_seed(11)
    values = torch.randint(0, 256, (400, 9), generator=g)
    reference = torch.cov(values.to(torch.float64).T)
    for dtype in (torch.uint8, torch.int32, torch.float16, torch.float64):
        acc = CovarianceAccumulator(9).update(values.to(dtype))
        assert acc.covariance.dtype == torch.float64
        assert _relative(acc.covariance, reference) <= 1e-12


def test_empty_batches_and_empty_merges_are_no_ops():
    x = _display_data(50, 6, seed=2)
    acc = CovarianceAccumulator(6).update(x[:0]).update(x).update(x[:0])
    acc.merge(CovarianceAccumulator(6))
    empty = CovarianceAccumulator(6).merge(acc)
    reference = torch.cov(x.to(torch.float64).T)
    for a in (acc, empty):
        assert a.n == 50
        assert _relative(a.covariance, reference) <= 1e-12


def test_state_dict_round_trip_continues_exactly():
    x = _display_data(600, 12, seed=8)
    acc = _accumulate(x[:400], [400])
    restored = CovarianceAccumulator(12).load_state_dict(acc.state_dict())
    assert restored.n == 400 and torch.equal(restored.mean, acc.mean)
    assert torch.equal(restored.scatter, acc.scatter)
    acc.update(x[400:])
    restored.update(x[400:])
    assert torch.equal(restored.scatter, acc.scatter)
    assert torch.equal(restored.mean, acc.mean)


def test_load_state_dict_validates():
    acc = CovarianceAccumulator(4)
    good = _accumulate(_display_data(10, 4, seed=1), [10]).state_dict()
    with pytest.raises(ValueError, match="missing keys"):
        acc.load_state_dict({"p": 4, "n": 1})
    with pytest.raises(ValueError, match="p = 5"):
        acc.load_state_dict({**good, "p": 5})
    with pytest.raises(ValueError, match="shapes"):
        acc.load_state_dict({**good, "scatter": torch.zeros(4, 3)})
    with pytest.raises(ValueError, match="n = -1"):
        acc.load_state_dict({**good, "n": -1})
    bad = good["scatter"].clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        acc.load_state_dict({**good, "scatter": bad})


def test_bad_input_raises_value_error():
    acc = CovarianceAccumulator(5)
    with pytest.raises(ValueError, match=r"shape \(b, 5\); got \(3, 4\)"):
        acc.update(torch.zeros(3, 4))
    with pytest.raises(ValueError, match=r"shape \(b, p\)"):
        acc.update(torch.zeros(5))
    for bad in (float("nan"), float("inf"), -float("inf")):
        x = torch.zeros(3, 5)
        x[1, 2] = bad
        with pytest.raises(ValueError, match="NaN or infinite"):
            acc.update(x)
    assert acc.n == 0 and float(acc.scatter.abs().max()) == 0.0  # refused before any work
    with pytest.raises(ValueError, match="real"):
        acc.update(torch.zeros(2, 5, dtype=torch.complex64))
    with pytest.raises(ValueError, match="different p"):
        acc.merge(CovarianceAccumulator(6))
    with pytest.raises(ValueError, match="at least 2 images"):
        _ = CovarianceAccumulator(5).update(torch.zeros(1, 5)).covariance
    for p in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="p must be"):
            CovarianceAccumulator(p)


def test_overflowing_and_non_finite_batches_are_refused_naming_the_batch():
    acc = CovarianceAccumulator(4).update(torch.randn(10, 4, dtype=torch.float64))
    before = acc.state_dict()
    huge = torch.zeros(6, 4, dtype=torch.float64)
    huge[3, 1] = 1e300  # finite, summable, but its square overflows the float64 scatter
    with pytest.raises(ValueError, match=r"batch of 6 images, images 10 to 15 .*overflow.*row 3"):
        acc.update(huge)
    with pytest.raises(ValueError, match=r"batch 7 \(6 images\).*\|x\| = 1e\+300"):
        acc.update(-huge, name="7")
    bad = torch.zeros(6, 4)
    bad[4, 0] = float("nan")
    with pytest.raises(ValueError, match=r"batch indices 60-65 \(6 images\).*NaN.*row 4"):
        acc.update(bad, name="indices 60-65")
    after = acc.state_dict()  # refused before any change
    assert after["n"] == before["n"] == 10
    assert torch.equal(after["mean"], before["mean"])
    assert torch.equal(after["scatter"], before["scatter"])
    # large but safe values are accepted, and float32 batches can never overflow
    acc.update(torch.full((2, 4), 1e140, dtype=torch.float64))
    assert bool(torch.isfinite(acc.scatter).all())
    acc32 = CovarianceAccumulator(3).update(torch.full((5, 3), 3e38, dtype=torch.float32))
    acc32.update(torch.full((5, 3), -3e38, dtype=torch.float32))
    assert bool(torch.isfinite(acc32.scatter).all())


def test_memory_budget_refused_before_allocating():
    # p = 10**6 would need 8 TB; the check happens before any allocation
    with pytest.raises(ValueError, match=r"max_bytes=.*raise max_bytes or reduce p"):
        CovarianceAccumulator(10**6)
    needed = CovarianceAccumulator.bytes_needed(2048)
    assert needed == 8 * (2048 * 2048 + 2048) + 8 * 2049 * 2048  # 33.6 MB state + chunk
    CovarianceAccumulator(2048, max_bytes=needed)
    with pytest.raises(ValueError, match="needs"):
        CovarianceAccumulator(2048, max_bytes=needed - 1)


def test_panel_partition_covers_every_column_once():
    for p in (1, 511, 512, 513, 600, 1024, 2048, 2100):
        panels = moments_module._panels(p)
        assert panels[0][0] == 0 and panels[-1][1] == p
        assert all(a[1] == b[0] for a, b in zip(panels, panels[1:], strict=False))


def test_sync_on_one_process_is_a_copy():
    from lightning_fabric import Fabric

    fabric = Fabric(accelerator="cpu", devices=1)
    acc = _accumulate(_display_data(30, 5, seed=4), [30])
    synced = acc.sync(fabric)
    assert synced is not acc and synced.n == 30
    assert torch.equal(synced.scatter, acc.scatter)


def test_docstring_examples_run():
    for name in ("", ".moments", ".hotelling", ".estimators", ".intervals", ".kprime"):
        module = importlib.import_module("torchstereo.stats" + name)
        result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, module.__name__


def test_covariance_accumulator_takes_numpy_batches():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 4))
    acc = CovarianceAccumulator(4).update(x[:20]).update(torch.from_numpy(x[20:]))
    reference = batch_moments(x)
    torch.testing.assert_close(acc.mean, torch.from_numpy(x.mean(axis=0)))
    torch.testing.assert_close(acc.covariance, reference.scatter / 49)
    acc32 = CovarianceAccumulator(4).update(x.astype(np.float32)[:, :])
    assert acc32.n == 50
    with pytest.raises(ValueError, match="real numeric array"):
        CovarianceAccumulator(4).update(np.array([["a", "b", "c", "d"]]))
    with pytest.raises(ValueError, match=r"shape \(b, 4\)"):
        CovarianceAccumulator(4).update(np.zeros((3, 5)))


def test_reused_chunk_workspace_never_mixes_accumulators_or_threads():
    """The CPU chunk buffer is shared by every update of a thread and kept per thread:
    interleaved updates of two accumulators, and updates from two threads at once, give
    bitwise the moments of the same updates run one accumulator at a time."""
    import threading

    x, y = _display_data(300, 24, seed=3), _display_data(300, 24, seed=4)

    def alone(data):
        return _accumulate(data, [70, 130, 100], chunk_rows=64)

    expected = [alone(x), alone(y)]
    a = CovarianceAccumulator(24, chunk_rows=64)
    b = CovarianceAccumulator(24, chunk_rows=64)
    for lo, hi in ((0, 70), (70, 200), (200, 300)):
        a.update(x[lo:hi])
        b.update(y[lo:hi])
    results, buffers = [None, None], [None, None]
    cpu = torch.device("cpu")

    def work(i, data):
        results[i] = alone(data)
        first = moments_module._chunk_workspace(8, 24, cpu).data_ptr()
        assert moments_module._chunk_workspace(4, 24, cpu).data_ptr() == first  # reused
        buffers[i] = moments_module._WORKSPACE.buffer  # kept alive: addresses stay distinct

    threads = [threading.Thread(target=work, args=(i, d)) for i, d in enumerate((x, y))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert buffers[0].data_ptr() != buffers[1].data_ptr()  # one buffer per thread
    for got in ((a, b), results):
        for acc, want in zip(got, expected, strict=True):
            assert torch.equal(acc.scatter, want.scatter) and torch.equal(acc.mean, want.mean)


def _deferred(p: int) -> CovarianceAccumulator:
    """An accumulator checking its batches as it does off the CPU (when its state is read)."""
    acc = CovarianceAccumulator(p)
    acc._first_bad = torch.full((), -1, dtype=torch.int64)
    return acc


def _batches_to_judge() -> list[tuple[str, torch.Tensor]]:
    """Batches on both sides of every refusal rule of ``chan_update_``."""
    nan, inf = torch.zeros(6, 4), torch.zeros(6, 4)
    nan[4, 0], inf[2, 3] = float("nan"), float("-inf")
    huge = torch.zeros(6, 4, dtype=torch.float64)
    huge[3, 1] = 1e300
    return [
        ("good float32", torch.randn(6, 4, generator=torch.Generator().manual_seed(3))),
        ("nan", nan),
        ("-inf", inf),
        ("float64 overflow", huge),
        ("float64 large but safe", torch.full((2, 4), 1e140, dtype=torch.float64)),
        ("float32 whose sum overflows", torch.full((5, 4), 3e38, dtype=torch.float32)),
        ("float64 nan", nan.double()),
        ("integers", torch.full((3, 4), 2**62, dtype=torch.int64)),
    ]


@pytest.mark.parametrize("name, batch", _batches_to_judge())
def test_the_deferred_check_flags_exactly_the_batches_refused_at_once(name, batch):
    base = torch.randn(10, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    refused = False
    try:
        CovarianceAccumulator(4).update(base).update(batch)
    except ValueError:
        refused = True
    deferred = _deferred(4).update(base).update(batch)
    assert int(deferred._first_bad) == (10 if refused else -1), name
    assert refused == (name in {"nan", "-inf", "float64 overflow", "float64 nan"})


def test_a_deferred_refusal_names_the_first_bad_batch_when_the_state_is_read():
    g = torch.Generator().manual_seed(2)
    acc = _deferred(4).update(torch.randn(10, 4, generator=g))
    copy = acc.clone()
    good = _deferred(4).update(torch.randn(5, 4, generator=g))
    bad = torch.zeros(6, 4)
    bad[1, 2] = float("nan")
    acc.update(bad).update(torch.randn(3, 4, generator=g)).update(bad)  # folded in all the same
    assert acc.n == 25 and int(acc._first_bad) == 10  # the first bad batch is kept
    reads = {
        "mean": lambda: acc.mean,
        "scatter": lambda: acc.scatter,
        "covariance": lambda: acc.covariance,
        "state_dict": acc.state_dict,
        "merge into": lambda: good.clone().merge(acc),
        "merge from": lambda: acc.clone().merge(good),
        "sync": lambda: acc.sync(type("OneRank", (), {"world_size": 1})()),
        "clone": lambda: acc.clone().mean,
    }
    for what, read in reads.items():
        with pytest.raises(ValueError, match=r"the batch from image 10 .*NaN"):
            read()
        assert acc.n == 25, what  # a read refuses; it changes nothing
    # the copy taken before the bad batch, and a restored state, are usable
    assert torch.isfinite(copy.covariance).all()
    acc.load_state_dict(copy.state_dict())  # back to the CPU's immediate checks
    assert acc._first_bad is None and torch.equal(acc.scatter, copy.scatter)


def test_deferred_and_immediate_checks_give_bitwise_equal_moments():
    x = _display_data(700, 33, seed=4)
    at_once = _accumulate(x, [300, 1, 399])
    deferred = _deferred(33)
    for chunk in x.split([300, 1, 399]):
        deferred.update(chunk)
    assert torch.equal(deferred.mean, at_once.mean)
    assert torch.equal(deferred.scatter, at_once.scatter)
    assert CovarianceAccumulator(3, device="meta")._first_bad is not None
    assert CovarianceAccumulator(3)._first_bad is None

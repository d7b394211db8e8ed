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

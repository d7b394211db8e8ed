"""Tests for the lumpy background: analytic moments (docs/design.md, Lumpy), empirical moments
at interior, face and corner voxels, the finite-count correction, count laws and the truncation
bound. Statistical tolerances are 4 standard errors computed from the sample size."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import torch
from _moments import empirical_cov, flat

from torchstereo.testing import lumps_reference
from torchstereo.volumes import Lumpy
from torchstereo.volumes._parallel import volume_threads
from torchstereo.volumes.base import volume_generators
from torchstereo.volumes.lumpy import FLUSH, PAPER_LUMP_AMPLITUDE, SLAB


def coords(shape, v):
    k, rest = divmod(v, shape[1] * shape[2])
    j, i = divmod(rest, shape[2])
    return np.array([k, j, i]) + 0.5 - np.array(shape) / 2


def stationary_poisson_cov(lumpy: Lumpy, r, s):
    """docs/design.md, Lumpy: K(r, r′) = (n̄/V)·a²·(πσ²)^(3/2)·exp(-|r - r′|²/(4σ²))."""
    v = lumpy.lump_variance
    density = lumpy.n_lumps / lumpy.box_volume
    return (
        density
        * lumpy.lump_amplitude**2
        * (math.pi * v) ** 1.5
        * math.exp(-float(((r - s) ** 2).sum()) / (4 * v))
    )


def test_paper_defaults():
    lumpy = Lumpy()
    assert lumpy.shape == (32, 32, 32)
    assert lumpy.n_lumps == 800 and lumpy.lump_variance == 3.0 and not lumpy.poisson
    assert lumpy.padding == 36.0  # 12 × the lump variance, per side
    assert lumpy.box_volume == 104.0**3
    assert lumpy.lump_amplitude == pytest.approx(0.03 * 255 / 32)
    assert lumpy.mean_value() == pytest.approx(
        800 / 104**3 * PAPER_LUMP_AMPLITUDE * (6 * math.pi) ** 1.5
    )
    # only about a tenth of the lumps can reach the cube
    assert 80 < lumpy.expected_drawn < 90


@pytest.mark.parametrize("poisson", [False, True])
def test_analytic_covariance_is_stationary_and_matches_design(poisson):
    lumpy = Lumpy(size=(10, 12, 14), poisson=poisson)
    shape = lumpy.shape
    voxels = [
        flat(shape, 0, 0, 0),
        flat(shape, 0, 0, 1),
        flat(shape, 9, 11, 13),
        flat(shape, 5, 6, 7),
        flat(shape, 0, 6, 7),
        flat(shape, 9, 0, 13),
        flat(shape, 4, 4, 4),
    ]
    cov = lumpy.covariance(torch.tensor(voxels))
    mu = lumpy.mean_value()
    correction = 0.0 if poisson else mu**2 / lumpy.n_lumps  # (n/V²)·L², L = a(2πσ²)^(3/2)
    for a, u in enumerate(voxels):
        for b, v in enumerate(voxels):
            expected = (
                stationary_poisson_cov(lumpy, coords(shape, u), coords(shape, v)) - correction
            )
            assert float(cov[a, b]) == pytest.approx(expected, rel=1e-6, abs=1e-8 * mu**2)
    assert torch.allclose(
        lumpy.mean(torch.tensor(voxels)), torch.full((7,), mu, dtype=torch.float64), rtol=1e-6
    )


def test_closed_form_integrals_against_quadrature_for_a_thin_padding():
    lumpy = Lumpy(
        size=6, n_lumps=20, lump_variance=2.0, lump_amplitude=1.0, padding=2.0, truncation=0.0
    )
    sigma2 = 2.0
    lo, hi = -5.0, 5.0
    shape = lumpy.shape
    u, v = flat(shape, 0, 0, 0), flat(shape, 2, 3, 5)
    r, s = coords(shape, u), coords(shape, v)

    def axis_integral(f):
        return scipy.integrate.quad(f, lo, hi, epsabs=1e-13, epsrel=1e-12)[0]

    l_r = np.prod(
        [axis_integral(lambda c, x=x: math.exp(-((x - c) ** 2) / (2 * sigma2))) for x in r]
    )
    l_s = np.prod(
        [axis_integral(lambda c, x=x: math.exp(-((x - c) ** 2) / (2 * sigma2))) for x in s]
    )
    overlap = np.prod(
        [
            axis_integral(
                lambda c, x=x, y=y: math.exp(-((x - c) ** 2 + (y - c) ** 2) / (2 * sigma2))
            )
            for x, y in zip(r, s, strict=True)
        ]
    )
    volume = 10.0**3
    expected = 20 / volume * overlap - 20 / volume**2 * l_r * l_s
    assert float(lumpy.covariance([u, v])[0, 1]) == pytest.approx(expected, rel=1e-10)
    assert float(lumpy.mean([u])[0]) == pytest.approx(20 / volume * l_r, rel=1e-10)


@pytest.mark.parametrize("poisson", [False, True])
def test_empirical_moments_paper_density_interior_faces_corners(poisson):
    # the paper's lump density, variance, amplitude and padding on a 12³ cube
    n_lumps = 800 * 84**3 / 104**3
    lumpy = Lumpy(size=12, n_lumps=n_lumps if poisson else round(n_lumps), poisson=poisson)
    shape = lumpy.shape
    corner, face, centre = flat(shape, 0, 0, 0), flat(shape, 6, 6, 0), flat(shape, 6, 6, 6)
    pairs = [
        (centre, centre),
        (centre, flat(shape, 6, 6, 7)),
        (centre, flat(shape, 6, 7, 7)),
        (centre, flat(shape, 7, 7, 7)),
        (centre, flat(shape, 6, 6, 9)),
        (corner, corner),
        (corner, flat(shape, 0, 0, 1)),
        (corner, flat(shape, 1, 1, 1)),
        (face, face),
        (face, flat(shape, 6, 6, 2)),
        (flat(shape, 11, 11, 11), flat(shape, 11, 10, 11)),
    ]
    n = 3000
    x = lumpy.sample(range(n), seed=21, stream=int(poisson)).reshape(n, -1).double()
    est, se = empirical_cov(x, pairs)
    analytic = np.array([float(lumpy.covariance([u, v])[0, 1]) for u, v in pairs])
    assert np.all(np.abs(est - analytic) < 4 * se)
    # stationarity: the analytic covariance depends on the offset only
    for (u, v), value in zip(pairs, analytic, strict=True):
        assert value == pytest.approx(
            stationary_poisson_cov(lumpy, coords(shape, u), coords(shape, v))
            - (0 if poisson else lumpy.mean_value() ** 2 / lumpy.n_lumps),
            rel=1e-6,
        )
    mean = x.mean(0)
    mean_se = x.std(0) / math.sqrt(n)
    for v in (corner, face, centre):
        assert abs(float(mean[v]) - lumpy.mean_value()) < 4 * float(mean_se[v])


def test_fixed_count_correction_is_visible_in_a_small_box():
    # (n/V²)·L² / K = (4πσ²)^(3/2)/V ≈ 13 % of the variance: fixed and Poisson counts differ
    kwargs = dict(size=6, n_lumps=20, lump_variance=2.0, lump_amplitude=1.0, padding=2.0)
    fixed = Lumpy(**kwargs)
    poisson = Lumpy(**kwargs, poisson=True)
    shape = fixed.shape
    pairs = [
        (flat(shape, 2, 2, 2), flat(shape, 2, 2, 2)),
        (flat(shape, 2, 2, 2), flat(shape, 3, 3, 3)),
        (flat(shape, 0, 0, 0), flat(shape, 0, 0, 0)),
        (flat(shape, 0, 0, 0), flat(shape, 5, 5, 5)),
    ]
    n = 12000
    for model, other in ((fixed, poisson), (poisson, fixed)):
        x = model.sample(range(n), seed=4).reshape(n, -1).double()
        est, se = empirical_cov(x, pairs)
        mine = np.array([float(model.covariance([u, v])[0, 1]) for u, v in pairs])
        theirs = np.array([float(other.covariance([u, v])[0, 1]) for u, v in pairs])
        assert np.all(np.abs(est - mine) < 4 * se)
        assert np.any(np.abs(est - theirs) > 4 * se)  # the test can tell the two apart
        # the thin padding makes the mean non-stationary; mean() is exact per voxel
        mean = x.mean(0)
        exact = model.mean(torch.arange(x.shape[1]))
        z = (mean - exact) / (x.std(0) / math.sqrt(n))
        assert float(z.abs().max()) < 4.5  # 216 voxels, Bonferroni-sized threshold
        assert float(exact[flat(shape, 0, 0, 0)]) < 0.95 * float(exact[flat(shape, 2, 2, 2)])


@pytest.mark.parametrize("poisson", [False, True])
def test_count_in_relevant_region_follows_binomial_or_poisson(poisson):
    lumpy = Lumpy(size=8, n_lumps=400, poisson=poisson)
    n = 4000
    gen = torch.Generator().manual_seed(8)
    counts = np.array([lumpy.draw_centres(gen).shape[0] for _ in range(n)], dtype=np.float64)
    mean = lumpy.expected_drawn
    var = mean if poisson else mean * (1 - lumpy.region_fraction)
    assert abs(counts.mean() - mean) < 4 * math.sqrt(var / n)
    centred2 = (counts - counts.mean()) ** 2
    assert abs(counts.var(ddof=1) - var) < 4 * centred2.std() / math.sqrt(n)


def test_centres_uniform_in_relevant_region():
    lumpy = Lumpy(size=8)
    gen = torch.Generator().manual_seed(3)
    centres = torch.cat([lumpy.draw_centres(gen) for _ in range(300)])
    lo, hi = lumpy._region[:, 0], lumpy._region[:, 1]
    assert bool(((centres >= lo) & (centres <= hi)).all())
    unit = (centres - lo) / (hi - lo)
    n = unit.shape[0]
    assert float((unit.mean(0) - 0.5).abs().max()) < 4 * math.sqrt(1 / 12 / n)


def test_no_truncation_draws_every_lump():
    lumpy = Lumpy(size=4, n_lumps=50, truncation=0.0)
    assert lumpy.region_fraction == 1.0
    assert lumpy.draw_centres(torch.Generator().manual_seed(0)).shape == (50, 3)


@pytest.mark.parametrize("truncation", [1e-2, 1e-6])
def test_truncation_error_below_bound_against_all_lumps(truncation):
    lumpy = Lumpy(size=16, truncation=truncation)
    a = lumpy.lump_amplitude
    gen = torch.Generator().manual_seed(12)
    lo_box, hi_box = lumpy._box[:, 0], lumpy._box[:, 1]
    lo_r, hi_r = lumpy._region[:, 0], lumpy._region[:, 1]
    largest_dropped = 0.0
    for _ in range(3):
        inside = lumpy.draw_centres(gen)
        # the other lumps of the same realisation: uniform in the padded box outside R
        missing = lumpy.n_lumps - inside.shape[0]
        outside = []
        while sum(o.shape[0] for o in outside) < missing:
            c = lo_box + torch.rand((4 * missing, 3), generator=gen, dtype=torch.float64) * (
                hi_box - lo_box
            )
            outside.append(c[~((c >= lo_r) & (c <= hi_r)).all(1)])
        outside = torch.cat(outside)[:missing]
        full = lumps_reference(torch.cat([inside, outside]), lumpy.shape, variance=3.0, amplitude=a)
        fast = lumpy.evaluate([inside])[0].double()  # slabs: drawn lumps may be left out
        dense = lumpy.evaluate([inside], method="dense")[0].double()
        relevant = lumps_reference(inside, lumpy.shape, variance=3.0, amplitude=a)
        assert torch.allclose(dense, relevant, rtol=1e-5, atol=1e-7)
        assert float((fast - relevant).abs().max()) <= lumpy.truncation_bound(0, len(inside)) + 1e-6
        bound = lumpy.truncation_bound(missing, inside.shape[0])
        assert float((full - fast).abs().max()) <= bound + 1e-6
        assert float((full - dense).abs().max()) <= bound + 1e-6
        # the bound's premise: no dropped lump exceeds ε·a at any voxel
        # (separable Gaussian: its largest voxel value is at the nearest voxel centre per axis)
        grid = torch.arange(16, dtype=torch.float64) + 0.5 - 8
        nearest2 = sum(
            (grid[None, :] - outside[:, k, None]).abs().min(1).values ** 2 for k in range(3)
        )
        peaks = a * torch.exp(-nearest2 / (2 * 3.0))
        assert float(peaks.max()) <= truncation * a * (1 + 1e-9)
        largest_dropped = max(largest_dropped, float(peaks.max()))
    if truncation == 1e-2:
        assert largest_dropped > 0.1 * truncation * a  # R is not needlessly large


@pytest.mark.parametrize("method", ["auto", "slabs", "dense"])
def test_evaluation_matches_reference_without_truncation(method):
    lumpy = Lumpy(size=(16, 18, 12), n_lumps=300, padding=4.0, truncation=0.0)
    gen = torch.Generator().manual_seed(1)
    centres = [lumpy.draw_centres(gen) for _ in range(3)]
    fast = lumpy.evaluate(centres, method=method).double()
    for b, c in enumerate(centres):
        ref = lumps_reference(c, lumpy.shape, variance=3.0, amplitude=lumpy.lump_amplitude)
        assert torch.allclose(fast[b], ref, rtol=1e-5, atol=1e-6 * float(ref.abs().max()))


def test_expected_truncation_loss_below_its_bound():
    lumpy = Lumpy(size=8, truncation=1e-3)
    mu = lumpy.mean_value()
    d_over = lumpy.reach / math.sqrt(lumpy.lump_variance * 2)
    loss = mu - lumpy.mean(torch.arange(8**3))
    assert float(loss.min()) > 0
    assert float(loss.max()) <= 3 * mu * math.erfc(d_over)


def test_lumpy_same_volumes_in_any_batching():
    for lumpy in (Lumpy(size=(6, 7, 8)), Lumpy(size=(6, 7, 8), poisson=True)):
        whole = lumpy.sample(range(40), seed=2)
        parts = torch.cat([lumpy.sample(range(40)[k : k + 7], seed=2) for k in range(0, 40, 7)])
        reverse = lumpy.sample(list(range(39, -1, -1)), seed=2).flip(0)
        scale = float(whole.abs().max())
        assert torch.allclose(whole, parts, rtol=0, atol=1e-6 * scale)
        assert torch.allclose(whole, reverse, rtol=0, atol=1e-6 * scale)
        assert not torch.allclose(whole, lumpy.sample(range(40), seed=2, stream=1))


def assert_slabs_match_dense(lumpy, centres):
    """Slab evaluation = dense evaluation, within the lumps left out plus float32 rounding."""
    with volume_threads():  # threads as in sample()
        slabs = lumpy.evaluate(centres, method="slabs").double()
        dense = lumpy.evaluate(centres, method="dense").double()
    assert slabs.shape == dense.shape == (len(centres), *lumpy.shape)
    rounding = 2e-6 * max(1.0, float(dense.abs().max()))
    for b, c in enumerate(centres):
        bound = lumpy.truncation_bound(0, c.shape[0])  # N_in·(ε + FLUSH)·|a|
        assert float((slabs[b] - dense[b]).abs().max()) <= bound + rounding
    return slabs, dense


@pytest.mark.parametrize(
    "kwargs, batch",
    [
        ({}, 256),  # the paper's cube, two threads
        ({}, 1),
        ({"size": (17, 9, 32)}, 3),  # ragged last slab
        ({"size": (3, 5, 7)}, 3),  # fewer planes than a slab
        ({"size": (6, 7, 8), "poisson": True}, 1),
        ({"size": (40, 12, 10), "truncation": 1e-2}, 3),  # many lumps left out of slabs
    ],
)
def test_slab_evaluation_matches_dense_within_the_bound(kwargs, batch):
    lumpy = Lumpy(**kwargs)
    gen = torch.Generator().manual_seed(batch)
    centres = [lumpy.draw_centres(gen) for _ in range(batch)]
    slabs, dense = assert_slabs_match_dense(lumpy, centres)
    if lumpy.truncation >= 1e-2 and lumpy.shape[0] > SLAB:
        # lumps were really left out, and each of them is worth less than ε·a where it is
        assert float((slabs - dense).abs().max()) > 1e-4
    if not kwargs:
        assert float((slabs - dense).abs().max()) < 1e-5  # below the float32 spacing of ~0.5


def test_slab_evaluation_without_truncation_equals_dense():
    lumpy = Lumpy(size=(20, 9, 11), n_lumps=150, padding=6.0, truncation=0.0)
    gen = torch.Generator().manual_seed(5)
    centres = [lumpy.draw_centres(gen) for _ in range(3)]
    slabs, dense = assert_slabs_match_dense(lumpy, centres)
    assert torch.allclose(slabs, dense, rtol=1e-5, atol=1e-6 * float(dense.abs().max()))
    for b, c in enumerate(centres):
        ref = lumps_reference(c, lumpy.shape, variance=3.0, amplitude=lumpy.lump_amplitude)
        assert torch.allclose(slabs[b], ref, rtol=1e-5, atol=1e-6 * float(ref.abs().max()))


def test_slab_evaluation_against_float64_reference_with_truncation():
    lumpy = Lumpy(size=(19, 16, 13))
    gen = torch.Generator().manual_seed(6)
    centres = [lumpy.draw_centres(gen) for _ in range(2)]
    slabs = lumpy.evaluate(centres, method="slabs").double()
    for b, c in enumerate(centres):
        ref = lumps_reference(c, lumpy.shape, variance=3.0, amplitude=lumpy.lump_amplitude)
        bound = lumpy.truncation_bound(0, c.shape[0])
        assert float((slabs[b] - ref).abs().max()) <= bound + 1e-6


def test_slab_evaluation_empty_and_crowded_volumes():
    lumpy = Lumpy(size=(12, 10, 9))
    gen = torch.Generator().manual_seed(7)
    empty = torch.zeros((0, 3), dtype=torch.float64)
    one = lumpy.draw_centres(gen)[:1]
    crowded = torch.cat([lumpy.draw_centres(gen) for _ in range(60)])  # ~3000 lumps
    centres = [empty, one, crowded, empty, lumpy.draw_centres(gen)]
    slabs, _ = assert_slabs_match_dense(lumpy, centres)
    assert torch.equal(slabs[0], torch.zeros(lumpy.shape, dtype=torch.float64))
    assert torch.equal(slabs[3], torch.zeros(lumpy.shape, dtype=torch.float64))
    assert float(slabs[2].min()) > 0
    # no lumps at all, and no volumes at all
    assert torch.equal(lumpy.evaluate([empty, empty], method="slabs"), torch.zeros(2, *lumpy.shape))
    assert lumpy.evaluate([], method="slabs").shape == (0, *lumpy.shape)


def test_evaluate_method_and_bound():
    lumpy = Lumpy(size=8)
    with pytest.raises(ValueError, match="method"):
        lumpy.evaluate([], method="tiles")
    a = lumpy.lump_amplitude
    assert lumpy.truncation_bound(3, 5) == pytest.approx((3 * 1e-6 + 5 * (1e-6 + FLUSH)) * a)
    assert Lumpy(size=8, truncation=0.0).truncation_bound(0, 7) == pytest.approx(7 * FLUSH * a)


def test_sample_is_the_evaluation_of_the_drawn_centres():
    lumpy = Lumpy(size=(9, 10, 11))
    indices = [5, 0, 77, 5]
    volumes = lumpy.sample(indices, seed=3, stream=1)
    generators = volume_generators(3, 1, torch.tensor(indices))
    expected = lumpy.evaluate([lumpy.draw_centres(g) for g in generators])
    assert torch.equal(volumes, expected)
    assert torch.equal(volumes[0], volumes[3])


def test_paper_volumes_same_in_any_batching():
    lumpy = Lumpy()
    whole = lumpy.sample(range(100), seed=8)  # two threads, several slab groups
    parts = torch.cat([lumpy.sample(range(100)[k : k + 37], seed=8) for k in range(0, 100, 37)])
    single = torch.cat([lumpy.sample([i], seed=8) for i in (0, 63, 99)])
    scale = float(whole.abs().max())
    assert torch.allclose(whole, parts, rtol=0, atol=1e-6 * scale)
    assert torch.allclose(whole[[0, 63, 99]], single, rtol=0, atol=1e-6 * scale)


def test_zero_lumps_give_zero_volumes():
    lumpy = Lumpy(size=4, n_lumps=0)
    assert torch.equal(lumpy.sample(range(3), seed=0), torch.zeros(3, 4, 4, 4))
    assert lumpy.mean_value() == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("poisson", [False, True])
def test_empirical_moments_paper_parameters_full_cube(poisson):
    lumpy = Lumpy(poisson=poisson)
    shape = lumpy.shape
    pairs = [
        (flat(shape, 16, 16, 16), flat(shape, 16, 16, 16)),
        (flat(shape, 16, 16, 16), flat(shape, 16, 17, 18)),
        (flat(shape, 0, 0, 0), flat(shape, 0, 0, 0)),
        (flat(shape, 0, 0, 0), flat(shape, 1, 0, 0)),
        (flat(shape, 31, 31, 31), flat(shape, 30, 31, 29)),
        (flat(shape, 0, 16, 16), flat(shape, 0, 16, 19)),
    ]
    voxels = torch.tensor(sorted({v for p in pairs for v in p}))
    n = 20000
    cols = []
    for start in range(0, n, 1000):
        batch = lumpy.sample(range(start, start + 1000), seed=99, stream=int(poisson))
        cols.append(batch.reshape(1000, -1)[:, voxels])
    x = torch.cat(cols).double()
    index = {int(v): k for k, v in enumerate(voxels)}
    est, se = empirical_cov(x, [(index[u], index[v]) for u, v in pairs])
    analytic = np.array([float(lumpy.covariance([u, v])[0, 1]) for u, v in pairs])
    assert np.all(np.abs(est - analytic) < 4 * se)
    assert abs(float(x.mean()) - lumpy.mean_value()) < 4 * float(x.std()) / math.sqrt(n)

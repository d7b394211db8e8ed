"""Tests for torchstereo.volumes: random streams, white noise, signals, units, clustered lumpy,
input checks. Statistical tolerances are 4 standard errors computed from the sample size."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _moments import empirical_cov, flat
from scipy.stats import norm

from torchstereo.random import _state_template, volume_keys
from torchstereo.volumes import (
    Background,
    ClusteredLumpy,
    Gaussian2D,
    Gaussian3D,
    Lumpy,
    WhiteNoise,
    data_to_display,
    display_to_data,
    volume_generator,
)
from torchstereo.volumes.clustered import blobs_reference, random_rotations
from torchstereo.volumes.white_noise import RNGS

# ---------------------------------------------------------------- random streams


def test_generator_state_layout_is_recognised():
    state = _state_template()
    assert state.dtype == np.uint8 and state.size >= 24 + 8 * 624


def test_volume_keys_are_distinct_over_seeds_streams_indices():
    keys = np.concatenate(
        [volume_keys(seed, stream, range(2000)) for seed in range(4) for stream in range(4)]
    )
    assert np.unique(keys).size == keys.size


def test_seeds_beyond_32_bits_give_different_streams():
    a = torch.rand(8, generator=volume_generator(5, 0, 0))
    b = torch.rand(8, generator=volume_generator(5 + 2**32, 0, 0))
    c = torch.rand(8, generator=volume_generator(5, 0, 0))
    assert not torch.equal(a, b)
    assert torch.equal(a, c)


def test_volume_generator_state_words_come_from_the_key():
    g = volume_generator(1, 2, 3)
    assert g.initial_seed() == int(volume_keys(1, 2, [3])[0])


# ---------------------------------------------------------------- white noise


@pytest.mark.parametrize("rng", RNGS)
def test_white_noise_same_volumes_in_any_batching_order_or_split(rng):
    noise = WhiteNoise(size=(5, 6, 7), rng=rng)
    reference = noise.sample(range(12), seed=3)
    halves = torch.cat([noise.sample(range(5), seed=3), noise.sample(range(5, 12), seed=3)])
    assert torch.equal(reference, halves)
    reverse = noise.sample(list(range(11, -1, -1)), seed=3)
    assert torch.equal(reverse.flip(0), reference)
    # three "processes" taking every third index, reassembled
    parts = {r: noise.sample(torch.arange(r, 12, 3, dtype=torch.int32), seed=3) for r in range(3)}
    for i in range(12):
        assert torch.equal(parts[i % 3][i // 3], reference[i])
    assert torch.equal(noise.sample(np.array([4, 4], dtype=np.uint16), seed=3)[1], reference[4])


@pytest.mark.parametrize("rng", RNGS)
def test_white_noise_seeds_and_streams_differ(rng):
    noise = WhiteNoise(size=4, rng=rng)
    base = noise.sample(range(3), seed=0)
    assert not torch.equal(base, noise.sample(range(3), seed=1))
    assert not torch.equal(base, noise.sample(range(3), seed=0, stream=1))
    assert not torch.equal(noise.sample([1], seed=0, stream=0), noise.sample([0], seed=0, stream=1))
    assert not torch.equal(base[0], base[1])


@pytest.mark.parametrize("rng", RNGS)
def test_white_noise_output_contract(rng):
    noise = WhiteNoise(size=(2, 3, 4), rng=rng)
    with pytest.raises(ValueError, match="rng must be one of"):
        WhiteNoise(size=4, rng="pcg64")
    out = noise.sample(range(5), seed=0, device="cpu")
    assert out.shape == (5, 2, 3, 4) and out.dtype == torch.float32
    assert noise.shape == (2, 3, 4)
    assert noise.sample([], seed=0).shape == (0, 2, 3, 4)


@pytest.mark.parametrize(
    "background",
    [
        WhiteNoise(size=(3, 4, 5)),
        WhiteNoise(size=(3, 4, 5), rng="philox"),
        Lumpy(size=(3, 4, 5)),
        ClusteredLumpy(size=(3, 4, 5), k_bar=1.0),
    ],
)
def test_sample_into_out_buffer(background):
    out = torch.full((6, 3, 4, 5), float("nan"))
    result = background.sample(range(6), seed=2, stream=1, out=out)
    assert result.data_ptr() == out.data_ptr()
    assert torch.equal(out, background.sample(range(6), seed=2, stream=1))
    for bad in (
        torch.empty(5, 3, 4, 5),
        torch.empty(6, 3, 4, 5, dtype=torch.float64),
        torch.empty(6, 5, 4, 3).transpose(1, 3),
    ):
        with pytest.raises(ValueError, match="out"):
            background.sample(range(6), seed=2, out=bad)


def test_white_variance_is_declared_by_white_noise_only():
    assert WhiteNoise(size=3).white_variance == 1.0
    noise = WhiteNoise(size=3, mean=2.0, std=0.5)
    assert noise.white_variance == 0.25
    # the declaration agrees with the covariance: K = σ²·I
    assert torch.equal(
        noise.covariance(torch.arange(4)), noise.white_variance * torch.eye(4, dtype=torch.float64)
    )
    assert Lumpy(size=3).white_variance is None
    assert ClusteredLumpy(size=3, k_bar=1.0).white_variance is None
    assert Background.white_variance.fget(WhiteNoise(size=3)) is None  # the base declares none


@pytest.mark.parametrize(
    "background", [WhiteNoise(size=3), Lumpy(size=3), ClusteredLumpy(size=3, k_bar=1.0)]
)
def test_simulated_backgrounds_have_unlimited_streams(background):
    assert background.streams is None and background.n_per_stream is None
    far = background.sample([2**40], seed=0, stream=2**63)
    assert far.shape == (1, 3, 3, 3) and bool(torch.isfinite(far).all())


def test_a_background_fills_batches_through_one_hook():
    """A subclass overriding _fill (volumes read, not drawn) keeps every argument check."""

    class Counting(Background):
        def _fill(self, index, seed, stream, out):
            return out.copy_((index + 10 * stream).float().view(-1, 1, 1, 1).expand_as(out))

        def mean_value(self):
            return 0.0

    background = Counting((1, 1, 2))
    buffer = torch.empty(3, 1, 1, 2)
    result = background.sample([4, 0, 4], seed=0, stream=1, out=buffer)
    assert result is buffer and buffer[:, 0, 0, 0].tolist() == [14.0, 10.0, 14.0]
    with pytest.raises(ValueError, match="indices"):
        background.sample([-1], seed=0)
    with pytest.raises(ValueError, match="out"):
        background.sample([0], seed=0, out=torch.empty(2, 1, 1, 2))

    class Undrawn(Background):  # neither _sample nor _fill
        def mean_value(self):
            return 0.0

    with pytest.raises(NotImplementedError, match="_sample"):
        Undrawn((1, 1, 1)).sample([0], seed=0)


@pytest.mark.parametrize("rng", RNGS)
def test_white_noise_mean_variance_and_no_correlation(rng):
    mean, std = 0.5, 2.0
    noise = WhiteNoise(size=(6, 7, 8), mean=mean, std=std, rng=rng)
    n = 4000
    x = noise.sample(range(n), seed=11).reshape(n, -1).double()
    p = x.shape[1]
    total = n * p
    assert abs(float(x.mean()) - mean) < 4 * std / math.sqrt(total)
    var = float(((x - mean) ** 2).mean())
    assert abs(var - std**2) < 4 * std**2 * math.sqrt(2 / total)
    assert noise.mean_value() == mean

    cov = torch.cov(x.T)
    off = cov[~torch.eye(p, dtype=torch.bool)] / std**2  # each ~ N(0, 1/n)
    pairs = off.numel() // 2
    threshold = norm.isf(1e-3 / (2 * pairs))  # Bonferroni over all pairs
    assert float(off.abs().max()) * math.sqrt(n) < threshold
    # weak correlations: n·r² averages to 1 over the pairs (each ~ χ²₁)
    chi = float((n * off**2).mean())
    assert abs(chi - 1) < 4 * math.sqrt(2 / pairs) + 4 / n
    # nearest neighbours along every axis
    v = (x - mean).reshape(n, 6, 7, 8)
    for axis in (1, 2, 3):
        a = v.narrow(axis, 0, v.shape[axis] - 1)
        b = v.narrow(axis, 1, v.shape[axis] - 1)
        assert abs(float((a * b).mean())) < 4 * std**2 / math.sqrt(a.numel())


def test_white_noise_covariance_matrix():
    noise = WhiteNoise(size=4, std=2.0)
    cov = noise.covariance(torch.tensor([0, 5, 5, 63]))
    expected = 4.0 * torch.tensor(
        [[1, 0, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 1]], dtype=torch.float64
    )
    assert cov.dtype == torch.float64
    assert torch.equal(cov, expected)
    assert noise.has_analytic_covariance


# ---------------------------------------------------------------- signals and units


def test_gaussian3d_peak_centre_and_sum():
    spot = Gaussian3D(size=32, variance=3.0, amplitude=0.7, center=(16, 16, 16))
    vol = spot.volume()
    assert vol.shape == (32, 32, 32) and vol.dtype == torch.float32
    assert float(vol.max()) == pytest.approx(0.7, rel=1e-7)
    assert np.unravel_index(int(vol.argmax()), vol.shape) == (16, 16, 16)
    assert float(vol.double().sum()) == pytest.approx(0.7 * (2 * math.pi * 3.0) ** 1.5, rel=1e-6)
    assert spot.integral() == pytest.approx(0.7 * (2 * math.pi * 3.0) ** 1.5)


def test_gaussian3d_default_centre_is_cube_centre_and_subvoxel_centres():
    vol = Gaussian3D(size=(8, 10, 12), variance=3.0).volume().double()
    # cube centre (3.5, 4.5, 5.5) lies between voxels: peak a·exp(-3/(8v))
    assert float(vol.max()) == pytest.approx(math.exp(-3 / (8 * 3.0)), rel=1e-6)
    spot = Gaussian3D(size=24, variance=2.0, amplitude=1.5, center=(11.3, 12.6, 10.05))
    v = spot.volume().double()
    grids = torch.meshgrid(*(torch.arange(24, dtype=torch.float64),) * 3, indexing="ij")
    centroid = [float((g * v).sum() / v.sum()) for g in grids]
    assert centroid == pytest.approx([11.3, 12.6, 10.05], abs=1e-6)
    assert float(v.sum()) == pytest.approx(1.5 * (4 * math.pi) ** 1.5, rel=1e-6)


def test_gaussian2d_peak_and_sum():
    image = Gaussian2D(size=(32, 40), variance=4.0, amplitude=0.4, center=(10, 20)).image()
    assert image.shape == (32, 40)
    assert float(image.max()) == pytest.approx(0.4, rel=1e-7)
    assert np.unravel_index(int(image.argmax()), image.shape) == (10, 20)
    assert float(image.double().sum()) == pytest.approx(0.4 * 2 * math.pi * 4.0, rel=1e-6)


def test_display_units_with_paper_numbers():
    assert display_to_data(0.05) == 0.3984375
    assert display_to_data(0.03) == pytest.approx(0.2390625, rel=1e-15)
    assert data_to_display(display_to_data(0.07)) == pytest.approx(0.07, rel=1e-15)
    t = torch.tensor([0.05, 0.09], dtype=torch.float64)
    assert torch.allclose(display_to_data(t), t * 255 / 32)
    assert torch.allclose(data_to_display(display_to_data(t)), t)


# ---------------------------------------------------------------- clustered lumpy


def clustered_small(**kw):
    params = dict(
        size=(6, 7, 8),
        k_bar=3.0,
        n_bar=4.0,
        lx=3.0,
        ly=1.5,
        lz=1.0,
        alpha=1.5,
        beta=0.8,
        sigma=1.5,
    )
    params.update(kw)
    return ClusteredLumpy(**params)


def test_random_rotations_are_haar():
    rot = random_rotations(20000, torch.Generator().manual_seed(0))
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(rot @ rot.transpose(1, 2), eye.expand_as(rot), atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(20000, dtype=torch.float64))
    n = rot.shape[0]
    # Haar: E[R_ij] = 0, E[R_ij²] = 1/3 (Var R_ij = 1/3, Var R_ij² = 4/45)
    assert float(rot.mean(0).abs().max()) < 4 * math.sqrt(1 / 3 / n)
    assert float(((rot**2).mean(0) - 1 / 3).abs().max()) < 4 * math.sqrt(4 / 45 / n)


@pytest.mark.parametrize("beta", [0.5, 0.8, 1.0, 2.0])
def test_clustered_blob_evaluation_matches_direct_formula(beta):
    texture = clustered_small(beta=beta)
    blobs = texture.draw_blobs(torch.Generator().manual_seed(2))
    positions, rotations = blobs
    # one blob exactly on a voxel centre (the cusp at r = 0)
    positions = torch.cat([positions, torch.tensor([[0.5, 0.0, 0.5]], dtype=torch.float64)])
    rotations = torch.cat([rotations, torch.eye(3, dtype=torch.float64)[None]])
    fast = texture.evaluate([(positions, rotations)])[0].double()
    slow = blobs_reference(
        positions, rotations, texture.shape, lengths=texture.lengths, alpha=1.5, beta=beta
    )
    assert torch.allclose(fast, slow, rtol=2e-5, atol=1e-6)


def test_clustered_blob_integral_closed_form():
    # β = 1: l = exp(-α·|Λ⁻¹Rᵀr|), ∫ l = 8π·lx·ly·lz/α³
    texture = clustered_small(beta=1.0, alpha=1.3)
    expected = 8 * math.pi * 3.0 * 1.5 * 1.0 / 1.3**3
    assert texture.blob_integral() == pytest.approx(expected, rel=1e-8)


def campbell_reference(texture: ClusteredLumpy, voxels, pairs, *, draws: int, seed: int):
    """Mean and covariance of the clustered texture by Campbell's theorem, Monte Carlo integrated.

    For a Poisson(λ|P|) number of clusters uniform in P, Poisson(N̄) blobs at c + σo:
    E b(r) = a λ|P| N̄ E[l(r - c - σo)],
    Cov(b(r), b(r′)) = a² λ|P| (N̄ E[l(r - c - σo) l(r′ - c - σo)]
                                 + N̄² E[l(r - c - σo) l(r′ - c - σo′)]),
    with c uniform in P, a Haar rotation, o, o′ iid standard normal. Returns estimates and
    their Monte Carlo standard errors.
    """
    g = torch.Generator().manual_seed(seed)
    lo = -torch.tensor(texture.shape, dtype=torch.float64) / 2 - texture.padding
    hi = -lo
    c = lo + torch.rand((draws, 3), generator=g, dtype=torch.float64) * (hi - lo)
    rot = random_rotations(draws, g)
    o1 = torch.randn((draws, 3), generator=g, dtype=torch.float64)
    o2 = torch.randn((draws, 3), generator=g, dtype=torch.float64)
    shape = torch.tensor(texture.shape, dtype=torch.float64)
    depth, height, width = texture.shape
    inv_len2 = 1.0 / torch.tensor(texture.lengths, dtype=torch.float64) ** 2

    def centre(v):
        k, rest = divmod(v, height * width)
        j, i = divmod(rest, width)
        return torch.tensor([k, j, i], dtype=torch.float64) + 0.5 - shape / 2

    def blob(r, o):
        d = r - c - texture.sigma * o
        dist = d.norm(dim=1)
        u = torch.einsum("ni,nij->nj", d / dist[:, None], rot)
        radius = 1.0 / torch.sqrt((u**2 * inv_len2).sum(1))
        return torch.exp(-texture.alpha * dist**texture.beta / radius)

    scale = texture.k_bar / texture.numel * texture.box_volume  # λ|P|
    values1 = {v: blob(centre(v), o1) for v in voxels}
    values2 = {v: blob(centre(v), o2) for v in voxels}
    mean = {v: scale * texture.n_bar * float(values1[v].mean()) for v in voxels}
    mean_se = {
        v: scale * texture.n_bar * float(values1[v].std()) / math.sqrt(draws) for v in voxels
    }
    cov, cov_se = [], []
    for u, v in pairs:
        f = texture.n_bar * values1[u] * values1[v] + texture.n_bar**2 * values1[u] * values2[v]
        cov.append(scale * float(f.mean()))
        cov_se.append(scale * float(f.std()) / math.sqrt(draws))
    return mean, mean_se, np.array(cov), np.array(cov_se)


def test_clustered_mean_and_covariance_against_campbell_reference():
    texture = clustered_small()
    shape = texture.shape
    corner, face, middle = flat(shape, 0, 0, 0), flat(shape, 0, 3, 4), flat(shape, 3, 3, 4)
    pairs = [
        (middle, middle),
        (middle, flat(shape, 3, 3, 5)),
        (middle, flat(shape, 4, 4, 4)),
        (corner, corner),
        (corner, flat(shape, 0, 1, 1)),
        (face, flat(shape, 1, 3, 4)),
        (corner, flat(shape, 5, 6, 7)),
    ]
    voxels = sorted({v for pair in pairs for v in pair})
    n = 6000
    x = texture.sample(range(n), seed=5).reshape(n, -1).double()
    ref_mean, ref_mean_se, ref_cov, ref_cov_se = campbell_reference(
        texture, voxels, pairs, draws=400_000, seed=9
    )
    analytic_mean = texture.mean(voxels)
    for k, v in enumerate(voxels):
        emp = float(x[:, v].mean())
        se = float(x[:, v].std()) / math.sqrt(n)
        assert abs(emp - ref_mean[v]) < 4 * math.hypot(se, ref_mean_se[v])
        assert float(analytic_mean[k]) == pytest.approx(ref_mean[v], abs=4 * ref_mean_se[v])
    est, se = empirical_cov(x, pairs)
    assert np.all(np.abs(est - ref_cov) < 4 * np.hypot(se, ref_cov_se))


@pytest.mark.slow
def test_clustered_moments_bochud_blob_shape_against_campbell_reference():
    # Bochud's long-tailed blob (β = 0.5, α = 2.1, 5 × 2 × 2) on a 10³ cube
    texture = ClusteredLumpy(size=10, k_bar=2.0, n_bar=10.0, sigma=2.0)
    shape = texture.shape
    centre, corner = flat(shape, 5, 5, 5), flat(shape, 0, 0, 0)
    pairs = [
        (centre, centre),
        (centre, flat(shape, 5, 5, 6)),
        (centre, flat(shape, 6, 7, 5)),
        (corner, corner),
        (corner, flat(shape, 0, 0, 1)),
        (corner, flat(shape, 9, 9, 9)),
    ]
    voxels = sorted({v for pair in pairs for v in pair})
    n = 8000
    x = torch.cat(
        [texture.sample(range(s, s + 500), seed=6).reshape(500, -1) for s in range(0, n, 500)]
    ).double()
    ref_mean, ref_mean_se, ref_cov, ref_cov_se = campbell_reference(
        texture, voxels, pairs, draws=2_000_000, seed=10
    )
    analytic_mean = texture.mean(voxels)
    for k, v in enumerate(voxels):
        se = float(x[:, v].std()) / math.sqrt(n)
        assert abs(float(x[:, v].mean()) - ref_mean[v]) < 4 * math.hypot(se, ref_mean_se[v])
        assert abs(float(analytic_mean[k]) - float(x[:, v].mean())) < 4 * se
    est, se = empirical_cov(x, pairs)
    assert np.all(np.abs(est - ref_cov) < 4 * np.hypot(se, ref_cov_se))


def test_clustered_mean_tends_to_stationary_mean_with_wide_padding():
    texture = clustered_small(beta=2.0, alpha=2.0, sigma=1.0, padding=12.0)
    assert texture.mean_value() == pytest.approx(texture.stationary_mean(), rel=1e-6)


def test_clustered_has_no_analytic_covariance():
    texture = clustered_small()
    assert not texture.has_analytic_covariance
    with pytest.raises(ValueError, match="covariance"):
        texture.covariance(torch.tensor([0, 1]))


def test_clustered_same_volumes_in_any_batching():
    texture = clustered_small()
    whole = texture.sample(range(6), seed=1, stream=1)
    parts = torch.cat(
        [texture.sample([0, 1], seed=1, stream=1), texture.sample(range(2, 6), seed=1, stream=1)]
    )
    assert torch.allclose(whole, parts, rtol=0, atol=1e-6 * float(whole.abs().max()))


# ---------------------------------------------------------------- input checks


@pytest.mark.parametrize(
    "factory, name",
    [
        (lambda: WhiteNoise(size=0), "size"),
        (lambda: WhiteNoise(size=(32, 0, 32)), "size"),
        (lambda: WhiteNoise(size=-3), "size"),
        (lambda: WhiteNoise(size=(4, 4)), "size"),
        (lambda: WhiteNoise(size=2.5), "size"),
        (lambda: WhiteNoise(std=0.0), "std"),
        (lambda: WhiteNoise(std=-1.0), "std"),
        (lambda: WhiteNoise(std=float("nan")), "std"),
        (lambda: WhiteNoise(mean=float("nan")), "mean"),
        (lambda: Lumpy(n_lumps=-1), "n_lumps"),
        (lambda: Lumpy(n_lumps=10.5), "n_lumps"),
        (lambda: Lumpy(n_lumps=float("nan"), poisson=True), "n_lumps"),
        (lambda: Lumpy(lump_variance=0.0), "lump_variance"),
        (lambda: Lumpy(lump_variance=float("nan")), "lump_variance"),
        (lambda: Lumpy(lump_amplitude=float("nan")), "lump_amplitude"),
        (lambda: Lumpy(padding=-1.0), "padding"),
        (lambda: Lumpy(truncation=1.0), "truncation"),
        (lambda: Lumpy(size=(0, 4, 4)), "size"),
        (lambda: ClusteredLumpy(k_bar=-1.0), "k_bar"),
        (lambda: ClusteredLumpy(n_bar=-0.5), "n_bar"),
        (lambda: ClusteredLumpy(sigma=0.0), "sigma"),
        (lambda: ClusteredLumpy(lx=-2.0), "lx"),
        (lambda: ClusteredLumpy(beta=float("nan")), "beta"),
        (lambda: Gaussian3D(variance=0.0), "variance"),
        (lambda: Gaussian3D(variance=float("nan")), "variance"),
        (lambda: Gaussian3D(center=(1.0, 2.0)), "center"),
        (lambda: Gaussian3D(center=(1.0, float("nan"), 2.0)), "center"),
        (lambda: Gaussian3D(amplitude=float("inf")), "amplitude"),
        (lambda: Gaussian2D(variance=-4.0), "variance"),
        (lambda: Gaussian2D(size=(0, 3)), "size"),
    ],
)
def test_bad_parameters_raise_naming_the_parameter(factory, name):
    with pytest.raises(ValueError, match=name):
        factory()


@pytest.mark.parametrize(
    "indices",
    [
        torch.tensor([0.0, 1.0]),
        torch.tensor([0, -1]),
        torch.tensor([[0, 1]]),
        torch.tensor([True, False]),
        [0, 1.5],
        [0, -2],
        np.array([0.0, 1.0]),
        range(-1, 2),
        "01",
    ],
)
def test_bad_indices_raise(indices):
    with pytest.raises(ValueError, match="indices"):
        WhiteNoise(size=2).sample(indices, seed=0)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(seed=-1), "seed"),
        (dict(seed=2**64), "seed"),
        (dict(seed=1.5), "seed"),
        (dict(seed=0, stream=-1), "stream"),
        (dict(seed=0, stream=2**64), "stream"),
    ],
)
def test_bad_seed_or_stream_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        WhiteNoise(size=2).sample(range(2), **kwargs)


def test_bad_covariance_voxels_raise():
    noise = WhiteNoise(size=2)
    with pytest.raises(ValueError, match="voxels"):
        noise.covariance(torch.tensor([8]))
    with pytest.raises(ValueError, match="voxels"):
        noise.covariance(torch.tensor([0.5]))

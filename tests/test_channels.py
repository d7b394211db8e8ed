"""Channelized observers: LG channels, Channelizer, Platiša CHOs, anthropomorphic observer."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchstereo.channels import (
    HUMAN_STEREO_ANGLES,
    Channelizer,
    InternalNoise,
    PlatisaCHO,
    dense_dog_2d,
    gaussian_energy,
    gaussian_response,
    internal_noise_covariance,
    laguerre_gauss,
    laguerre_gauss_2d,
    laguerre_gauss_3d,
    slice_templates,
)
from torchstereo.channels.laguerre_gauss import centred_radius_squared


def _gaussian(shape, sigma, *, amplitude=1.0, center=None):
    c = tuple((n - 1) / 2 for n in shape) if center is None else center
    r2 = torch.from_numpy(centred_radius_squared(shape, c))
    return amplitude * torch.exp(-r2 / (2 * sigma**2))


def hotelling_snr2(delta, covariance, rtol=1e-4):
    """Reference ``ΔᵀK⁺Δ`` (Eq. 4) by NumPy's SVD pseudo-inverse, singular values ≤ rtol·σmax
    dropped: another algorithm than the library's eigendecomposition."""
    d = np.asarray(delta, dtype=np.float64).reshape(-1)
    k = covariance.to_dense() if isinstance(covariance, torch.Tensor) else covariance
    return float(d @ np.linalg.pinv(np.asarray(k, dtype=np.float64), rcond=rtol) @ d)


def _sparse_eye(p, scale=1.0):
    i = torch.arange(p)
    values = torch.full((p,), scale, dtype=torch.float64)
    return torch.sparse_coo_tensor(torch.stack([i, i]), values, (p, p), check_invariants=True)


def _gram_error(u):
    flat = u.reshape(u.shape[0], -1)
    return float((flat @ flat.T - torch.eye(u.shape[0], dtype=torch.float64)).abs().max())


# --- LG channels -------------------------------------------------------------------------


def test_lg_2d_matches_textbook_formula():
    a, shape, center = 9.0, (20, 24), (11.0, 9.25)
    u = laguerre_gauss_2d(6, a, shape, center=center)
    r2 = torch.from_numpy(centred_radius_squared(shape, center))
    t = 2 * math.pi * r2 / a**2
    for j in range(6):
        ref = (
            math.sqrt(2)
            / a
            * torch.exp(-math.pi * r2 / a**2)
            * torch.special.laguerre_polynomial_l(t, j)
        )
        torch.testing.assert_close(u[j], ref, rtol=1e-10, atol=1e-13)


def test_lg_orthonormal_in_the_limit():
    # Sampled Gram matrix → I as the image grows to hold the channels' support.
    errors = [_gram_error(laguerre_gauss_2d(8, 12.0, n)) for n in (24, 48, 96)]
    assert errors[0] > errors[1] > errors[2] and errors[0] > 1e-2 and errors[2] < 1e-10
    assert _gram_error(laguerre_gauss_3d(6, 8.0, 40)) < 1e-6
    assert _gram_error(laguerre_gauss(6, 8.0, (160,))) < 1e-10


@pytest.mark.parametrize(
    "ndim, shape, width, sigma",
    [(1, (200,), 7.0, 2.5), (2, (96, 96), 11.0, 3.0), (3, (48, 48, 48), 9.0, 2.0)],
)
def test_lg_outputs_of_gaussian_match_closed_form(ndim, shape, width, sigma):
    offset = (0.75, -1.5, 2.0)[:ndim]
    center = tuple((n - 1) / 2 + o for n, o in zip(shape, offset, strict=True))
    u = laguerre_gauss(7, width, shape, center=center)
    img = _gaussian(shape, sigma, amplitude=1.7, center=center)
    v = (u * img).reshape(7, -1).sum(1)
    closed = gaussian_response(7, width, sigma, amplitude=1.7, ndim=ndim)
    torch.testing.assert_close(v, closed, rtol=1e-9, atol=1e-12)
    # a matched width (a² = 2πσ²) puts the whole Gaussian into channel 0
    matched = gaussian_response(4, math.sqrt(2 * math.pi) * sigma, sigma, ndim=ndim)
    assert float(matched[1:].abs().max()) < 1e-12 * float(matched[0])
    assert abs(float(matched[0] ** 2) - gaussian_energy(sigma, ndim=ndim)) < 1e-9


def test_lg_centred_on_the_volume_signals():
    """Default centres agree with torchstereo.volumes' Gaussian signals (voxel-index units)."""
    from torchstereo.volumes import Gaussian2D, Gaussian3D

    for spot, channels, ndim in [
        (
            Gaussian3D(size=(30, 32, 34), variance=4.0, amplitude=0.5).volume(),
            laguerre_gauss_3d(5, 8.0, (30, 32, 34)),
            3,
        ),
        (
            Gaussian2D(size=(31, 40), variance=4.0, amplitude=0.5).image(),
            laguerre_gauss_2d(5, 8.0, (31, 40)),
            2,
        ),
    ]:
        v = (channels * spot.double()).reshape(5, -1).sum(1)
        closed = gaussian_response(5, 8.0, 2.0, amplitude=0.5, ndim=ndim)
        torch.testing.assert_close(v, closed, rtol=1e-6, atol=1e-7)


def test_lg_checks():
    with pytest.raises(ValueError, match="n_channels"):
        laguerre_gauss_2d(0, 5.0, 16)
    with pytest.raises(ValueError, match="width"):
        laguerre_gauss_2d(3, -1.0, 16)
    with pytest.raises(ValueError, match="shape"):
        laguerre_gauss_2d(3, 5.0, (16, 16, 16))
    with pytest.raises(ValueError, match="center"):
        laguerre_gauss_2d(3, 5.0, 16, center=(1.0,))


# --- Channelizer and the channelized Hotelling SNR ---------------------------------------


def test_channelizer_matches_its_matrix_and_layout():
    gen = torch.Generator().manual_seed(1)
    u2 = laguerre_gauss_2d(3, 6.0, (8, 10))
    x = torch.randn(5, 2, 8, 10, generator=gen)
    per_view = Channelizer(channels=u2)
    out = per_view(x)
    assert out.shape == (5, 6) and out.dtype == torch.float64
    torch.testing.assert_close(out[:, :3], torch.einsum("bhw,nhw->bn", x[:, 0].double(), u2))
    torch.testing.assert_close(out[:, 3:], torch.einsum("bhw,nhw->bn", x[:, 1].double(), u2))
    torch.testing.assert_close(out, x.double().reshape(5, -1) @ per_view.matrix((2, 8, 10)))
    whole = Channelizer(channels=torch.randn(4, 2, 8, 10, generator=gen, dtype=torch.float64))
    torch.testing.assert_close(whole(x), x.double().reshape(5, -1) @ whole.matrix((2, 8, 10)))
    assert per_view.n_outputs(2) == 6 and whole.n_outputs(2) == 4
    with pytest.raises(ValueError, match="expect"):
        per_view(torch.zeros(1, 2, 8, 8))
    with pytest.raises(ValueError, match="expect"):
        whole(torch.zeros(1, 3, 8, 10))
    with pytest.raises(ValueError, match="channels must be"):
        Channelizer(channels=torch.zeros(8, 10))


@pytest.mark.parametrize("width", [9.0, 3.0])
def test_lg_cho_reaches_hotelling_in_white_noise(width):
    """SNR² = ΔᵀU(UᵀKU)⁻¹UᵀΔ → ΔᵀK⁻¹Δ as channels are added (K = σ²I, Gaussian signal)."""
    shape, sigma, var = (32, 32), 2.0, 0.7
    delta = _gaussian(shape, sigma, amplitude=0.4).reshape(1, *shape)
    cov = _sparse_eye(32 * 32, var)
    hotelling = float((delta**2).sum()) / var  # ΔᵀK⁻¹Δ for K = σ²I
    snr2 = []
    for n in range(1, 9):
        dv, kv = Channelizer(channels=laguerre_gauss_2d(n, width, shape)).moments(delta, cov)
        snr2.append(hotelling_snr2(dv, kv))
    ratio = np.array(snr2) / hotelling
    assert np.all(np.diff(ratio) >= -1e-12) and ratio[-1] <= 1 + 1e-10  # nested subspaces
    assert ratio[0] < 0.9  # one mismatched channel is not enough …
    assert ratio[-1] > 0.999  # … eight reach the Hotelling SNR to 0.1 %
    # The continuum prediction Σ v_j² / ‖s‖² (closed form) agrees with the sampled channels.
    closed = gaussian_response(8, width, sigma, amplitude=0.4).pow(2).cumsum(0)
    np.testing.assert_allclose(
        ratio, (closed / gaussian_energy(sigma, amplitude=0.4)).numpy(), rtol=2e-3
    )


def test_stereo_cho_concatenates_views():
    shape = (16, 16)
    u = laguerre_gauss_2d(4, 5.0, shape)
    cho = Channelizer(channels=u)
    d1 = _gaussian(shape, 1.5)
    single = hotelling_snr2(
        *Channelizer(channels=u).moments(d1[None], torch.eye(256, dtype=torch.float64))
    )
    delta = torch.stack([d1, d1])
    # independent views: information adds up
    indep = hotelling_snr2(*cho.moments(delta, _sparse_eye(512)))
    torch.testing.assert_close(indep, 2 * single, rtol=1e-10, atol=0)
    # identical views (β = 0): the second view is a copy and the pseudo-inverse ignores it
    eye = torch.eye(256, dtype=torch.float64)
    same = torch.cat([torch.cat([eye, eye], 1), torch.cat([eye, eye], 1)], 0)
    torch.testing.assert_close(hotelling_snr2(*cho.moments(delta, same)), single, rtol=1e-8, atol=0)


# --- Platiša et al. designs --------------------------------------------------------------


@pytest.fixture(scope="module")
def white_volume():
    shape = (12, 16, 16)
    delta = _gaussian(shape, 1.6, amplitude=0.5)
    return shape, delta, _sparse_eye(math.prod(shape))


def test_platisa_designs_white_noise(white_volume):
    shape, delta, cov = white_volume
    kw = dict(n_channels=5, width=6.0, shape=shape)
    full3d = float((delta**2).sum())
    ss = PlatisaCHO(design="ss", **kw)
    assert ss.p == 5
    two_d = Channelizer(channels=ss.channels).moments(
        delta[6][None], torch.eye(256, dtype=torch.float64)
    )
    torch.testing.assert_close(ss.snr2(delta, cov), hotelling_snr2(*two_d), rtol=1e-10, atol=0)
    # all per-slice channel outputs together (D·n features): the multi-slice reference
    per_slice = hotelling_snr2(*Channelizer(channels=ss.channels).moments(delta, cov))
    msa, msb = PlatisaCHO(design="msa", **kw), PlatisaCHO(design="msb", **kw)
    assert msa.p == msb.p == 12 and msa.needs_training
    # White noise, separable signal: slice scores are independent, so both two-stage designs
    # recover every slice's information.
    torch.testing.assert_close(msa.snr2(delta, cov), per_slice, rtol=1e-8, atol=0)
    torch.testing.assert_close(msb.snr2(delta, cov), per_slice, rtol=1e-8, atol=0)
    # msCHO_c: one Hotelling observer on the concatenated slice outputs = the reference
    msc = PlatisaCHO(design="msc", **kw)
    assert msc.p == 5 * 12
    torch.testing.assert_close(msc.snr2(delta, cov), per_slice, rtol=1e-10, atol=0)
    reduced = [
        PlatisaCHO(design="msc", n_depth_channels=m, **kw).snr2(delta, cov) for m in (1, 2, 4, 6)
    ]
    assert all(b >= a - 1e-12 for a, b in zip(reduced, reduced[1:], strict=False))
    assert reduced[0] < 0.95 * per_slice and 0.999 * per_slice < reduced[-1] <= per_slice
    assert PlatisaCHO(design="msc", n_depth_channels=4, **kw).p == 20
    v = [
        PlatisaCHO(design="v", n_channels=n, width=6.0, shape=shape).snr2(delta, cov)
        for n in (1, 4, 8)
    ]
    assert v[0] < v[1] < v[2] <= full3d and v[2] > 0.995 * full3d
    assert ss.snr2(delta, cov) < per_slice <= full3d + 1e-9


def test_msb_differs_from_msa_when_slices_differ():
    """Correlated slices with a slice-dependent signal shape: one template (b) loses to a (a)."""
    shape = (5, 12, 12)
    gen = torch.Generator().manual_seed(2)
    delta = torch.stack([_gaussian(shape[1:], 1.0 + 0.5 * z) for z in range(5)])
    a = torch.randn(720, 720, generator=gen, dtype=torch.float64) / 30
    cov = a @ a.T + torch.eye(720, dtype=torch.float64)
    kw = dict(n_channels=4, width=5.0, shape=shape)
    sa, sb = (
        PlatisaCHO(design="msa", **kw).snr2(delta, cov),
        PlatisaCHO(design="msb", **kw).snr2(delta, cov),
    )
    full = hotelling_snr2(
        *Channelizer(channels=laguerre_gauss_2d(4, 5.0, (12, 12))).moments(delta, cov)
    )
    assert sb < sa <= full + 1e-9


def test_slice_templates_blocks():
    n, d = 3, 4
    gen = torch.Generator().manual_seed(3)
    a = torch.randn(n * d, n * d, generator=gen, dtype=torch.float64)
    cov = a @ a.T + torch.eye(n * d, dtype=torch.float64)
    delta = torch.randn(n * d, generator=gen, dtype=torch.float64)
    w = slice_templates(delta, cov, n_channels=n, variant="msa")
    for z in range(d):
        s = slice(z * n, (z + 1) * n)
        torch.testing.assert_close(w[z], torch.linalg.solve(cov[s, s], delta[s]))
    wb = slice_templates(delta, cov, n_channels=n, variant="msb", slice_index=1)
    torch.testing.assert_close(wb, torch.linalg.solve(cov[3:6, 3:6], delta[3:6]).expand(d, n))
    with pytest.raises(ValueError, match="multiple"):
        slice_templates(delta[:-1], cov, n_channels=n, variant="msa")
    with pytest.raises(ValueError, match="variant"):
        slice_templates(delta, cov, n_channels=n, variant="msc")


def test_platisa_checks():
    with pytest.raises(ValueError, match="design"):
        PlatisaCHO(design="x", n_channels=2, width=3.0, shape=8)
    with pytest.raises(ValueError, match="slice_index"):
        PlatisaCHO(design="ss", n_channels=2, width=3.0, shape=8, slice_index=8)
    with pytest.raises(ValueError, match="single stage"):
        PlatisaCHO(design="v", n_channels=2, width=3.0, shape=8).fit(torch.zeros(2), torch.eye(2))
    with pytest.raises(ValueError, match="delta must have shape"):
        PlatisaCHO(design="v", n_channels=2, width=3.0, shape=8).snr2(
            torch.zeros(8, 8), torch.eye(64)
        )


def test_msa_two_stage_from_samples():
    """Stage-1 training on sampled volumes, then the fixed stage-2 channels on new volumes."""
    shape, m = (6, 10, 10), 3000
    gen = torch.Generator().manual_seed(5)
    delta = _gaussian(shape, 1.5, amplitude=0.6)
    cho = PlatisaCHO(design="msa", n_channels=3, width=4.0, shape=shape)
    train = cho.stage1(torch.randn(m, *shape, generator=gen))
    final = cho.fit(cho.stage1(delta[None].float())[0], torch.cov(train.T))
    cov = _sparse_eye(600)
    fitted = hotelling_snr2(*final.moments(delta, cov))  # exact SNR² of the trained channels
    optimum = cho.snr2(delta, cov)
    assert optimum * 0.99 < fitted <= optimum + 1e-9  # training loss O(n/m)
    absent = final(torch.randn(m, *shape, generator=gen))
    present = final(torch.randn(m, *shape, generator=gen) + delta.float())
    d_hat = present.mean(0) - absent.mean(0)
    k_hat = 0.5 * (torch.cov(absent.T) + torch.cov(present.T))
    t = hotelling_snr2(d_hat, k_hat)
    # T − SNR²: mean-difference noise (var 8·SNR²/m) and covariance noise (rel. var 2/(2m));
    # bias ≈ SNR²·p/(2m) + 2p/m with p = 6 final-stage channels.
    se = math.sqrt(8 * fitted / m + fitted**2 / m)
    assert abs(t - fitted) < 4 * se + fitted * 6 / (2 * m) + 12 / m


# --- Anthropomorphic observer ------------------------------------------------------------


def test_dense_dog_frequency_response():
    n = 256
    u = dense_dog_2d(n, n_channels=7, center=(128, 128))  # on the ifftshift origin
    spectrum = torch.fft.fft2(torch.fft.ifftshift(u, dim=(-2, -1))).real
    rho = torch.fft.fftfreq(n, dtype=torch.float64)
    radial = torch.sqrt(rho[:, None] ** 2 + rho[None, :] ** 2)
    sigmas = 0.005 * 1.4 ** torch.arange(1, 8, dtype=torch.float64)
    for j, s in enumerate(sigmas):
        want = torch.exp(-0.5 * (radial / (1.67 * s)) ** 2) - torch.exp(-0.5 * (radial / s) ** 2)
        torch.testing.assert_close(spectrum[j], want, rtol=0, atol=1e-6)
        assert abs(float(u[j].sum())) < 1e-6  # no response to a uniform field


def test_anthropomorphic_experiment():
    """experiment=anthropomorphic: D-DOG channels on both views at a human stereo angle, with
    internal noise on the channel outputs."""
    from hydra.utils import instantiate

    from torchstereo.config import compose

    cfg = compose(["experiment=anthropomorphic"])
    lo, hi = HUMAN_STEREO_ANGLES
    assert lo <= cfg.render.beta <= hi and cfg.render.n_cameras == 2
    spec = instantiate(cfg.channels)
    assert spec.kind == "dense_dog" and spec.internal_noise_std > 0
    cho = spec.build(2, (24, 24))
    torch.testing.assert_close(cho.channels, dense_dog_2d(24, n_channels=spec.n_channels))
    noise = spec.internal_noise(cho.n_outputs(2))
    want = torch.full((2 * spec.n_channels,), spec.internal_noise_std, dtype=torch.float64)
    torch.testing.assert_close(noise.std, want, rtol=1e-7, atol=0)


def test_proportional_internal_noise():
    """K_int = ε·diag(K_v): for independent channels SNR² scales exactly by 1/(1 + ε)."""
    kv = torch.diag(torch.tensor([1.0, 4.0, 0.5], dtype=torch.float64))
    dv = torch.tensor([0.3, -1.0, 0.2], dtype=torch.float64)
    base = hotelling_snr2(dv, kv)
    noisy = [hotelling_snr2(dv, kv + internal_noise_covariance(kv, e)) for e in (0.1, 0.5, 2.0)]
    np.testing.assert_allclose(noisy, [base / 1.1, base / 1.5, base / 3.0], rtol=1e-12)
    full = kv + 1.0
    torch.testing.assert_close(
        internal_noise_covariance(full, 0.5), torch.diag(0.5 * torch.diagonal(full))
    )
    with pytest.raises(ValueError, match="fraction"):
        internal_noise_covariance(kv, -1.0)


def test_internal_noise_samples():
    std = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    noise = InternalNoise(std=std)
    x = torch.zeros(4000, 3, dtype=torch.float64)
    y = noise(x, indices=range(4000), seed=3)
    assert torch.equal(y[100:110], noise(x[:10], indices=range(100, 110), seed=3))
    assert not torch.equal(y, noise(x, indices=range(4000), seed=3, stream=1))
    assert not torch.equal(y, InternalNoise(std=std, key=1)(x, indices=range(4000), seed=3))
    # seeds s and s + 2**32 are different runs; an image's noise ignores its batch
    assert not torch.equal(y[:10], noise(x[:10], indices=range(10), seed=3 + 2**32))
    shuffled = [3999, 17, 2500]
    assert torch.equal(noise(x[:3], indices=shuffled, seed=3), y[shuffled])
    var, n = y.var(0), y.shape[0]
    assert bool(((var - std**2).abs() < 4 * std**2 * math.sqrt(2 / (n - 1))).all())
    with pytest.raises(ValueError, match=r"\[B, 3\]"):
        noise(torch.zeros(2, 4))


def test_stereo_cho_outputs_feed_the_stats_estimators():
    """Channel outputs → CovarianceAccumulator → estimators with p = number of channels."""
    from torchstereo.stats import CovarianceAccumulator, snr_known_difference, snr_unknown_means

    shape, m, sigma_n = (16, 16), 4000, 1.3
    gen = torch.Generator().manual_seed(8)
    cho = Channelizer(channels=laguerre_gauss_2d(4, 6.0, shape))
    signal = torch.stack([_gaussian(shape, 2.0, amplitude=0.25)] * 2)  # same spot in both eyes
    exact = math.sqrt(hotelling_snr2(*cho.moments(signal, _sparse_eye(512, sigma_n**2))))
    absent, present = CovarianceAccumulator(8), CovarianceAccumulator(8)
    for _ in range(4):  # four batches, as a run accumulates them
        absent.update(cho(sigma_n * torch.randn(m // 4, 2, *shape, generator=gen)))
        noisy = sigma_n * torch.randn(m // 4, 2, *shape, generator=gen) + signal.float()
        present.update(cho(noisy))
    delta_v = cho(signal[None].float())[0]
    known = snr_known_difference(delta_v, absent)
    unknown = snr_unknown_means(absent, present)
    assert known.p == unknown.p == 8 and known.rank == 8
    se = exact / math.sqrt(2 * (m - 8))
    assert abs(known.snr - exact) < 4 * se and known.ci_low < exact < known.ci_high
    # Unknown means: Δ̂ adds variance 2/m per whitened direction (var SNR̂ ≈ 2/m), the pooled
    # covariance (2m − 2 degrees of freedom) relative variance ≈ SNR²/(4m).
    se_u = math.sqrt(2 / m + exact**2 / (4 * m) + 2 * 8 / (m**2 * exact**2))
    assert abs(unknown.snr - exact) < 4 * se_u and unknown.ci_low < exact < unknown.ci_high


def test_channelizer_takes_numpy_images_as_tensors():
    import numpy as np

    from torchstereo.channels import Channelizer, laguerre_gauss_2d

    cho = Channelizer(channels=laguerre_gauss_2d(3, 6.0, 16))
    images = np.random.default_rng(0).normal(size=(4, 2, 16, 16)).astype(np.float32)
    assert torch.equal(cho(images), cho(torch.from_numpy(images.copy())))

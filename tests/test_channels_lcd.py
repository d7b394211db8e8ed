"""The channel sets and the NPWE observer of the FDA's LCD_CT toolbox.

Each formula is checked against a computation written out here (loops over pixels or
frequencies, frequency responses, the closed-form white-noise SNR), and the channels and
decision variables against LCD_CT's own Matlab functions: tests/fixtures/lcd_ct/reference.npz
holds what ``gabor_cho_2d``, ``dog_cho_2d``, ``npwe_2d`` and ``get_insert_radius`` returned when
run unmodified in GNU Octave (provenance.json: repository, commit, blob ids, Octave version),
on image sets that make_reference.py builds from NumPy's raw PCG64 stream and the tests rebuild
(make_reference.py regenerates the file).
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from torchstereo.channels import (
    DENSE_DOG_LCD_CT,
    SPARSE_DOG,
    channel_width_for_signal,
    dense_dog_2d,
    dog_frequency_response,
    eye_filter,
    eye_filter_2d,
    gabor_2d,
    gaussian_diameter,
    insert_diameter,
    laguerre_gauss_2d,
    linear_decision_variables,
    npwe_template,
    sparse_dog_2d,
)
from torchstereo.config import ChannelSpec, ConfigError, PlatisaSpec

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "lcd_ct"
EPS = float(np.finfo(np.float64).eps)


def _generator():
    """The fixture generator (its image sets are rebuilt here, not stored)."""
    spec = importlib.util.spec_from_file_location(
        "lcd_ct_reference", FIXTURES / "make_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def lcd():
    """LCD_CT's outputs, and the image sets they were computed on (float64)."""
    with np.load(FIXTURES / "reference.npz") as data:
        ref = {key: data[key] for key in data.files}
    generator = _generator()
    for name in generator.SETS:
        for cls in ("sa", "sp"):
            ref[f"{name}_{cls}"] = generator.image_set(name, cls == "sp")
    return ref


def _max_rel(ours, theirs) -> float:
    ours, theirs = np.asarray(ours, dtype=np.float64), np.asarray(theirs, dtype=np.float64)
    assert ours.shape == theirs.shape
    return float(np.abs(ours - theirs).max() / np.abs(theirs).max())


def _mann_whitney(t0, t1) -> float:
    """Empirical AUC P(t1 > t0) + ½P(t1 = t0) by the pair count."""
    diff = np.asarray(t1)[:, None] - np.asarray(t0)[None, :]
    return float(((diff > 0) + 0.5 * (diff == 0)).mean())


def _snr(t0, t1) -> float:
    """LCD_CT's SNR: the mean difference over the root mean of the two variances (N − 1)."""
    return float((t1.mean() - t0.mean()) / math.sqrt((t1.var(ddof=1) + t0.var(ddof=1)) / 2))


def _cho(u, train0, train1, test0, test1):
    """A CHO written out as LCD_CT's: channel outputs, pooled covariance, w = K⁺s; the test
    scores and the condition number of K on the singular values pinv keeps."""
    flat = np.asarray(u, dtype=np.float64).reshape(u.shape[0], -1).T

    def outputs(g):
        return g.reshape(g.shape[0], -1) @ flat

    v0, v1 = outputs(train0), outputs(train1)
    s = v1.mean(0) - v0.mean(0)
    k = (np.cov(v0, rowvar=False) + np.cov(v1, rowvar=False)) / 2
    singular = np.linalg.svd(k, compute_uv=False)
    rtol = max(k.shape) * EPS  # Matlab's and Octave's pinv tolerance, relative to σ_max
    kept = singular[singular > rtol * singular[0]]
    w = np.linalg.pinv(k, rcond=rtol) @ s
    return outputs(test0) @ w, outputs(test1) @ w, float(kept[0] / kept[-1])


def _centred_gaussian(shape, variance, amplitude=1.0):
    cy, cx = ((n - 1) / 2 for n in shape)
    y, x = np.mgrid[: shape[0], : shape[1]]
    return amplitude * np.exp(-((y - cy) ** 2 + (x - cx) ** 2) / (2 * variance))


# --- Gabor ----------------------------------------------------------------------------------


def test_gabor_matches_the_formula_written_out_pixel_by_pixel():
    shape, center, f_max = (9, 12), (3.5, 7.25), 0.2
    phases, n_orient = (0.0, math.pi / 2), 3
    u = gabor_2d(
        shape, n_bands=2, n_orientations=n_orient, phases=phases, f_max=f_max, center=center
    ).numpy()
    assert u.shape == (2 * 3 * 2, *shape) and u.dtype == np.float64
    f0, index = f_max, 0
    for _band in range(2):
        f1 = f0 / 2
        fc, wf = (f0 + f1) / 2, f0 - f1
        ws = 4 * math.log(2) / (math.pi * wf)
        for k in range(n_orient):
            theta = k * math.pi / n_orient
            for phase in phases:
                for row in range(shape[0]):
                    for col in range(shape[1]):
                        x, y = col - center[1], row - center[0]
                        envelope = math.exp(-4 * math.log(2) * (x * x + y * y) / ws**2)
                        carrier = math.cos(
                            2 * math.pi * fc * (x * math.cos(theta) + y * math.sin(theta)) + phase
                        )
                        assert u[index, row, col] == pytest.approx(envelope * carrier, abs=1e-14)
                index += 1
        f0 = f1


def test_gabor_bands_peak_at_their_centre_with_the_octave_width():
    """|DFT| of a channel peaks at ±f_c along θ, and its half-maximum width is the band's
    width f_b/2: the octave band, measured on the spectrum, not from the formula."""
    n = 257
    u = gabor_2d(n).numpy()
    for band in (0, 1):
        upper = (1 / 8) / 2**band
        for k in range(4):
            spectrum = np.abs(np.fft.fftshift(np.fft.fft2(u[band * 4 + k])))
            row, col = np.unravel_index(np.argmax(spectrum), spectrum.shape)
            fy, fx = (row - n // 2) / n, (col - n // 2) / n
            theta = k * math.pi / 4
            target = 0.75 * upper * np.array([math.sin(theta), math.cos(theta)])
            assert min(np.hypot(*(np.array([fy, fx]) - s * target)) for s in (1, -1)) <= 1 / n
        # half-maximum width along the θ = 0 axis through the peak (linear interpolation)
        profile = np.abs(np.fft.fftshift(np.fft.fft2(u[band * 4])))[n // 2]
        peak = int(np.argmax(profile))
        half = profile[peak] / 2
        edges = []
        for step in (1, -1):
            i = peak
            while profile[i + step] > half:
                i += step
            edges.append(i + step * (profile[i] - half) / (profile[i] - profile[i + step]))
        assert abs(abs(edges[0] - edges[1]) / n - upper / 2) <= 0.5 / n


def test_gabor_quadrature_pairs_are_orthogonal_and_even_channels_symmetric():
    """Centred, the phase-0 channels are even and the phase-π/2 ones odd under r → −r, so
    each pair is orthogonal over the image (a sum over pixels, not the formula)."""
    u = gabor_2d((21, 25), n_bands=3, phases=(0.0, math.pi / 2)).numpy()
    even, odd = u[0::2], u[1::2]
    assert np.allclose(even, even[:, ::-1, ::-1], rtol=0, atol=1e-15)
    assert np.allclose(odd, -odd[:, ::-1, ::-1], rtol=0, atol=1e-15)
    inner = (even * odd).sum(axis=(1, 2))
    assert np.abs(inner).max() <= 1e-12 * (even * even).sum(axis=(1, 2)).max()


def test_gabor_checks():
    with pytest.raises(ValueError, match="n_orientations"):
        gabor_2d(9, n_orientations=0)
    with pytest.raises(ValueError, match="f_max"):
        gabor_2d(9, f_max=0.75)
    with pytest.raises(ValueError, match="phases"):
        gabor_2d(9, phases=())
    with pytest.raises(ValueError, match="n_bands"):
        gabor_2d(9, n_bands=1.5)


# --- sparse DoG -----------------------------------------------------------------------------


def _profile(rho, sigma, q):
    return np.exp(-0.5 * (rho / (q * sigma)) ** 2) - np.exp(-0.5 * (rho / sigma) ** 2)


@pytest.mark.parametrize("n", [15, 21])
def test_sparse_dog_dft_channels_have_the_sampled_profile_as_their_spectrum(n):
    u = sparse_dog_2d(n).numpy()
    f = np.fft.fftfreq(n)
    rho = np.hypot(f[:, None], f[None, :])
    for j in range(3):
        spectrum = np.fft.fft2(np.fft.ifftshift(u[j]))  # centre (n − 1)/2 to the origin
        want = _profile(rho, 0.015 * 2.0**j, 2.0)
        assert np.abs(spectrum - want).max() <= 1e-13
        assert abs(u[j].sum()) <= 1e-15  # C_j(0) = 0: no response to a uniform field


def test_sparse_dog_dft_is_the_direct_sum_on_lcd_ct_grid_for_even_off_centre_images():
    shape, center = (6, 8), (2.0, 4.5)
    u = sparse_dog_2d(shape, n_channels=2, sigma0=0.05, alpha=1.5, q=1.8, center=center).numpy()
    fy = [(k - (shape[0] - 1) / 2) / shape[0] for k in range(shape[0])]
    fx = [(k - (shape[1] - 1) / 2) / shape[1] for k in range(shape[1])]
    for j in range(2):
        sigma = 0.05 * 1.5**j
        for row in range(shape[0]):
            for col in range(shape[1]):
                total = 0j
                for a in fy:
                    for b in fx:
                        c = _profile(math.hypot(a, b), sigma, 1.8)
                        phase = 2 * math.pi * (a * (row - center[0]) + b * (col - center[1]))
                        total += c * complex(math.cos(phase), math.sin(phase))
                assert abs(total.imag) <= 1e-13
                assert u[j, row, col] == pytest.approx(total.real / (6 * 8), abs=1e-15)


def test_sparse_dog_analytic_is_the_dense_dog_formula_one_step_of_alpha_down():
    """dense_dog_2d indexes σ_j = σ₀αʲ, LCD_CT σ₀α^(j−1): the same channels, shifted."""
    shape, center = (17, 20), (8.0, 9.5)
    dense = dense_dog_2d(shape, n_channels=4, sigma0=0.02, alpha=1.6, q=1.7, center=center)
    sparse = sparse_dog_2d(
        shape, n_channels=4, sigma0=0.02 * 1.6, alpha=1.6, q=1.7, sampling="analytic", center=center
    )
    assert torch.allclose(dense, sparse, rtol=1e-13, atol=1e-16)
    # the analytic and the periodic (dft) channels approach one another on large images
    big_a = sparse_dog_2d(161, sampling="analytic")
    big_d = sparse_dog_2d(161, sampling="dft")
    assert float((big_a - big_d).abs().max() / big_d.abs().max()) < 1e-3


def test_dog_frequency_response_and_checks():
    rho = np.linspace(0, 0.5, 11)
    got = dog_frequency_response(rho, **SPARSE_DOG)
    for j in range(3):
        assert np.allclose(got[j], _profile(rho, 0.015 * 2**j, 2.0), rtol=1e-15, atol=0)
    with pytest.raises(ValueError, match="sampling"):
        sparse_dog_2d(9, sampling="fft")
    with pytest.raises(ValueError, match="alpha"):
        sparse_dog_2d(9, alpha=1.0)
    with pytest.raises(ValueError, match="n_channels"):
        sparse_dog_2d(9, n_channels=0)


# --- NPWE -----------------------------------------------------------------------------------


def test_eye_filter_at_the_dft_frequencies_and_its_peak():
    shape, pixel, mm_deg = (9, 12), 0.5, 8.0
    e = eye_filter_2d(shape, pixel_size=pixel, mm_per_degree=mm_deg).numpy()
    for row in range(shape[0]):
        for col in range(shape[1]):
            ky = row if row <= shape[0] // 2 else row - shape[0]
            kx = col if col < shape[1] // 2 else col - shape[1]
            f = math.hypot(ky / shape[0], kx / shape[1]) / pixel * mm_deg  # cycles/degree
            assert e[row, col] == pytest.approx(f**1.3 * math.exp(-0.04 * f * f), rel=1e-13)
    f = np.linspace(0, 20, 200001)
    assert f[np.argmax(eye_filter(f))] == pytest.approx(math.sqrt(1.3 / (2 * 0.04)), abs=1e-4)
    # LCD_CT's grid, (k − (n−1)/2)/(n − 1), is the DFT grid scaled by n/(n − 1) for odd n
    odd = eye_filter_2d(15, grid="lcd_ct", pixel_size=0.4)
    assert torch.allclose(odd, eye_filter_2d(15, pixel_size=0.4 * 14 / 15), rtol=1e-13, atol=0)


def test_npwe_template_is_the_circular_convolution_with_the_squared_eye_kernel():
    shape = (5, 6)
    rng = np.random.default_rng(3)
    delta = rng.standard_normal(shape)
    e = eye_filter_2d(shape, pixel_size=1.0, mm_per_degree=10.0).numpy()
    kernel = np.zeros(shape)  # h = F⁻¹[E²] by the direct inverse DFT sum
    for y in range(shape[0]):
        for x in range(shape[1]):
            total = 0j
            for ky in range(shape[0]):
                for kx in range(shape[1]):
                    phase = 2 * math.pi * (ky * y / shape[0] + kx * x / shape[1])
                    total += e[ky, kx] ** 2 * complex(math.cos(phase), math.sin(phase))
            kernel[y, x] = total.real / (shape[0] * shape[1])
    want = np.zeros(shape)
    for y in range(shape[0]):
        for x in range(shape[1]):
            for v in range(shape[0]):
                for w in range(shape[1]):
                    want[y, x] += kernel[(y - v) % shape[0], (x - w) % shape[1]] * delta[v, w]
    got = npwe_template(delta, e)
    assert isinstance(got, np.ndarray) and np.allclose(got, want, rtol=0, atol=1e-12)
    stereo = npwe_template(torch.from_numpy(np.stack([delta, 2 * delta])), torch.from_numpy(e))
    assert isinstance(stereo, torch.Tensor) and torch.allclose(stereo[1], 2 * stereo[0])
    assert np.array_equal(npwe_template(delta), delta)  # NPW: E ≡ 1
    images = rng.standard_normal((4, *shape))
    t = linear_decision_variables(got, images)
    assert np.allclose(t, [(got * g).sum() for g in images], rtol=1e-14)
    with pytest.raises(ValueError, match="eye_filter"):
        npwe_template(delta, e[:4])
    with pytest.raises(ValueError, match="images"):
        linear_decision_variables(got, images[:, :4])
    with pytest.raises(ValueError, match="grid"):
        eye_filter_2d(9, grid="centred")


# --- width=auto -----------------------------------------------------------------------------


def test_lcd_ct_width_rule_and_the_diameter_of_a_gaussian():
    yy, xx = np.mgrid[:40, :40]
    disk = (yy - 20.3) ** 2 + (xx - 18.0) ** 2 <= 7.5**2
    rows = [r for r in range(40) if disk[r].any()]
    assert insert_diameter(disk) == rows[-1] - rows[0] + 1 == 15
    assert channel_width_for_signal(diameter=15) == pytest.approx(10.0)
    # a disk of diameter 4σ has the Gaussian's second moment ⟨r²⟩ = 2σ² (midpoint rule)
    sigma = 1.7
    radius = gaussian_diameter(sigma**2) / 2
    h = radius / 2000
    r = (np.arange(2000) + 0.5) * h
    disk_moment = (r**3).sum() * h / ((r.sum()) * h)
    assert disk_moment == pytest.approx(2 * sigma**2, rel=1e-6)
    assert channel_width_for_signal(variance=4.0) == pytest.approx(2 / 3 * 8)
    with pytest.raises(ValueError, match="exactly one"):
        channel_width_for_signal(diameter=3.0, variance=1.0)
    with pytest.raises(ValueError, match="no non-zero"):
        insert_diameter(np.zeros((4, 4)))


def test_channel_spec_width_auto_is_resolved_from_the_signal():
    spec = ChannelSpec(kind="laguerre_gauss", n_channels=5, width="auto")
    with pytest.raises(ConfigError, match="for_signal"):
        spec.build(2, (15, 15))
    resolved = spec.for_signal(variance=4.0)
    assert resolved.width == pytest.approx(16 / 3)
    assert torch.equal(resolved.build(2, (15, 15)).channels, laguerre_gauss_2d(5, 16 / 3, 15))
    assert spec.for_signal(diameter=9).width == pytest.approx(6.0)
    assert ChannelSpec(width=3.0).for_signal(variance=4.0).width == 3.0
    with pytest.raises(ConfigError, match="width"):
        ChannelSpec(kind="gabor", n_channels=16, width="auto")
    with pytest.raises(ConfigError, match="width"):
        PlatisaSpec(width="auto")
    with pytest.raises(ConfigError, match="width=auto"):
        spec.for_signal()


def test_channel_spec_builds_the_lcd_ct_sets():
    gabor = ChannelSpec(kind="gabor", n_channels=16).build(2, (15, 15))
    assert torch.equal(gabor.channels, gabor_2d(15)) and gabor.n_outputs(2) == 32
    variant = ChannelSpec(
        kind="gabor", n_channels=12, n_bands=2, n_orientations=3, phases=[0.0, 1.5]
    ).build(1, (15, 15))
    assert torch.equal(
        variant.channels, gabor_2d(15, n_bands=2, n_orientations=3, phases=(0.0, 1.5))
    )
    with pytest.raises(ConfigError, match="n_bands × n_orientations"):
        ChannelSpec(kind="gabor", n_channels=10)
    sparse = ChannelSpec(kind="sparse_dog", n_channels=3).build(1, (15, 15))
    assert torch.equal(sparse.channels, sparse_dog_2d(15))
    analytic = ChannelSpec(kind="sparse_dog", n_channels=3, sampling="analytic", q=1.5)
    assert torch.equal(
        analytic.build(1, (9, 9)).channels, sparse_dog_2d(9, q=1.5, sampling="analytic")
    )
    dense = ChannelSpec(kind="dense_dog", n_channels=10).build(1, (15, 15))
    assert torch.equal(dense.channels, dense_dog_2d(15))  # unchanged
    tuned = ChannelSpec(kind="dense_dog", n_channels=4, sigma0=0.01, alpha=1.5, q=1.8)
    assert torch.equal(
        tuned.build(1, (9, 9)).channels,
        dense_dog_2d(9, n_channels=4, sigma0=0.01, alpha=1.5, q=1.8),
    )
    with pytest.raises(ConfigError, match="analytically"):
        ChannelSpec(kind="dense_dog", sampling="dft")
    with pytest.raises(ConfigError, match="sampling"):
        ChannelSpec(kind="sparse_dog", n_channels=3, sampling="fft")
    with pytest.raises(ConfigError, match="alpha"):
        ChannelSpec(kind="sparse_dog", n_channels=3, alpha=0.5)


def test_channel_config_files_compose():
    from hydra.utils import instantiate

    from torchstereo.config import compose

    for option, n in (("gabor", 16), ("sparse_dog", 3)):
        spec = instantiate(compose([f"channels={option}"]).channels)
        assert spec.kind == option and spec.build(2, (15, 15)).n_outputs(2) == 2 * n
    cfg = compose(["channels=laguerre_gauss", "channels.width=auto"])
    spec = instantiate(cfg.channels).for_signal(variance=float(cfg.signal.variance))
    assert spec.width == pytest.approx(8 / 3 * math.sqrt(float(cfg.signal.variance)))


# --- agreement with LCD_CT (its Matlab code run in Octave) ----------------------------------


def test_fixture_provenance_names_the_lcd_ct_commit():
    provenance = json.loads((FIXTURES / "provenance.json").read_text())
    assert provenance["repository"].endswith("DIDSR/LCD_CT")
    assert len(provenance["commit"]) == 40 and provenance["octave"].startswith("GNU Octave")


def test_channels_equal_lcd_ct_channels(lcd):
    assert _max_rel(gabor_2d(15), lcd["g_ch"]) < 1e-14
    assert (
        _max_rel(gabor_2d(15, n_bands=2, n_orientations=3, phases=(0, math.pi / 2)), lcd["h_ch"])
        < 1e-14
    )
    assert _max_rel(gabor_2d(16), lcd["e_ch"]) < 1e-14
    assert _max_rel(sparse_dog_2d(15), lcd["s_ch"]) < 1e-14
    assert _max_rel(sparse_dog_2d(15, **DENSE_DOG_LCD_CT), lcd["d_ch"]) < 1e-14
    # the project's dense_dog is not LCD_CT's dense DoG (σ₀αʲ against σ₀α^(j−1), analytic)
    assert _max_rel(dense_dog_2d(15), lcd["d_ch"]) > 0.5


CASES = {  # key in reference.npz: (our channels, training set, test set)
    "h": (lambda: gabor_2d(15, n_bands=2, n_orientations=3, phases=(0, math.pi / 2)), "tr", "te"),
    "s": (lambda: sparse_dog_2d(15), "tr", "te"),
    "d": (lambda: sparse_dog_2d(15, **DENSE_DOG_LCD_CT), "tr", "te"),
    "G": (lambda: gabor_2d(63), "big_tr", "big_te"),
    "S": (lambda: sparse_dog_2d(63), "big_tr", "big_te"),
    "D": (lambda: sparse_dog_2d(63, **DENSE_DOG_LCD_CT), "big_tr", "big_te"),
    "g": (lambda: gabor_2d(15), "tr", "te"),
    "e": (lambda: gabor_2d(16), "ev", "ev"),  # LCD_CT's call here trains and tests alike
}


def _lcd_cho(lcd, key):
    channels, train, test = CASES[key]
    sets = (lcd[f"{train}_sa"], lcd[f"{train}_sp"], lcd[f"{test}_sa"], lcd[f"{test}_sp"])
    t0, t1, kappa = _cho(channels().numpy(), *sets)
    scale = max(np.abs(lcd[f"{key}_tsa"]).max(), np.abs(lcd[f"{key}_tsp"]).max())
    error = max(np.abs(t0 - lcd[f"{key}_tsa"]).max(), np.abs(t1 - lcd[f"{key}_tsp"]).max())
    return t0, t1, kappa, error / scale


@pytest.mark.parametrize("key", ["h", "s", "d", "G", "S", "D"])
def test_cho_on_these_channels_gives_lcd_ct_decision_variables(lcd, key):
    """Where K is well conditioned on what pinv keeps, the decision variables agree to
    round-off amplified by that condition number, and the SNR and AUC with them."""
    t0, t1, kappa, error = _lcd_cho(lcd, key)
    tolerance = 1e-13 + 100 * kappa * EPS
    assert error < tolerance
    assert _snr(t0, t1) == pytest.approx(float(lcd[f"{key}_snr"]), rel=tolerance)
    assert _mann_whitney(t0, t1) == pytest.approx(float(lcd[f"{key}_auc"]), abs=1e-12)
    if key in "GSD":  # the 63 × 63 channels, compared on their central row
        u = CASES[key][0]().numpy()
        assert _max_rel(u[:, 31, :], lcd[f"{key}_row"]) < 1e-14


@pytest.mark.parametrize("key", ["g", "e"])
def test_lcd_ct_default_gabor_cho_is_round_off_bound_on_small_rois(lcd, key):
    """On 15 × 15 and 16 × 16 ROIs the low Gabor bands (FWHM 113 and 226 pixels) are nearly
    collinear: cond(K) > 10¹², so LCD_CT's own decision variables hold only about
    cond(K)·ε relative digits. The channels agree to round-off (above); the scores within
    that bound, and the AUC (a rank statistic) to round-off."""
    t0, t1, kappa, error = _lcd_cho(lcd, key)
    assert kappa > 1e12
    assert error < kappa * EPS
    assert _snr(t0, t1) == pytest.approx(float(lcd[f"{key}_snr"]), rel=kappa * EPS)
    assert _mann_whitney(t0, t1) == pytest.approx(float(lcd[f"{key}_auc"]), abs=1e-12)


def test_npwe_gives_lcd_ct_decision_variables(lcd):
    n = 15 * 15
    e = eye_filter_2d(15, grid="lcd_ct")
    assert _max_rel(np.fft.fftshift(np.fft.ifft2(e.numpy())).real, lcd["n_eye"]) < 1e-14
    delta = lcd["tr_sp"].mean(0) - lcd["tr_sa"].mean(0)
    assert _max_rel(delta, lcd["n_sig"]) < 1e-14
    w = npwe_template(delta, e.numpy())
    assert _max_rel(w / n, lcd["n_tpl"]) < 1e-13  # LCD_CT's tplimg is w/(H·W)
    for eye, key, template, scale in (("eye", "n", w, n), ("no eye", "p", delta, 1 / n)):
        t0 = linear_decision_variables(template, lcd["te_sa"]) * scale
        t1 = linear_decision_variables(template, lcd["te_sp"]) * scale
        assert _max_rel(t0, lcd[f"{key}_tsa"]) < 1e-13, eye
        assert _max_rel(t1, lcd[f"{key}_tsp"]) < 1e-13, eye
        assert _snr(t0, t1) == pytest.approx(float(lcd[f"{key}_snr"]), rel=1e-12)
        assert _mann_whitney(t0, t1) == pytest.approx(float(lcd[f"{key}_auc"]), abs=1e-12)
    assert _max_rel(npwe_template(delta), lcd["p_tpl"]) < 1e-14
    big = lcd["big_tr_sp"].mean(0) - lcd["big_tr_sa"].mean(0)
    w = npwe_template(big, eye_filter_2d(63, grid="lcd_ct"))
    t0, t1 = (linear_decision_variables(w, lcd[f"big_te_{c}"]) * 63**2 for c in ("sa", "sp"))
    assert _max_rel(t0, lcd["N_tsa"]) < 1e-13 and _max_rel(t1, lcd["N_tsp"]) < 1e-13
    assert _snr(t0, t1) == pytest.approx(float(lcd["N_snr"]), rel=1e-12)
    assert _mann_whitney(t0, t1) == pytest.approx(float(lcd["N_auc"]), abs=1e-12)


def test_insert_diameter_is_lcd_ct_insert_radius(lcd):
    assert insert_diameter(lcd["disk"]) == int(lcd["insert_r"])


# --- white noise: the SNR the closed forms give ---------------------------------------------


def _scores_se(snr: float, n: int) -> float:
    """SE of the two-sample SNR (t̄₁ − t̄₀)/s with n per class: √(2/n + SNR²/(4n))."""
    return math.sqrt(2 / n + snr**2 / (4 * n))


def _white_outputs(rng, u, delta, sigma, n, chunk=1000):
    """Channel outputs ``[n, k]`` of n images σ·N(0, I) + Δ, generated chunk by chunk."""
    flat = u.reshape(u.shape[0], -1).T
    out = []
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        g = sigma * rng.standard_normal((m, delta.size)) + delta.reshape(-1)
        out.append(g @ flat)
    return np.concatenate(out)


@pytest.mark.parametrize("kind", ["gabor", "sparse_dog"])
def test_cho_snr_on_white_noise_matches_the_closed_form(kind):
    """SNR² = ΔᵀU(σ²UᵀU)⁻¹UᵀΔ for a CHO on white noise; the trained CHO's test SNR is within
    4 SE of it (plus its O(p/(n·SNR)) training deficit)."""
    shape, sigma, n = (33, 33), 1.5, 4000
    n_channels = 16 if kind == "gabor" else 3
    spec = ChannelSpec(kind=kind, n_channels=n_channels)
    u = spec.build(1, shape).channels.numpy()
    amplitude = 1.0 if kind == "gabor" else 0.6
    delta = _centred_gaussian(shape, 4.0, amplitude)
    um = u.reshape(u.shape[0], -1).T
    d_v = um.T @ delta.reshape(-1)
    snr_true = math.sqrt(d_v @ np.linalg.solve(sigma**2 * um.T @ um, d_v))
    assert 1.0 < snr_true < 4.0
    rng = np.random.default_rng(27)
    zero = np.zeros(shape)
    v0, v1 = (_white_outputs(rng, u, d, sigma, n) for d in (zero, delta))
    s = v1.mean(0) - v0.mean(0)
    w = np.linalg.solve((np.cov(v0, rowvar=False) + np.cov(v1, rowvar=False)) / 2, s)
    t0, t1 = (_white_outputs(rng, u, d, sigma, n) @ w for d in (zero, delta))
    deficit = n_channels / (n * snr_true)
    assert abs(_snr(t0, t1) - snr_true) <= 4 * _scores_se(snr_true, n) + deficit


def test_npwe_snr_on_white_noise_matches_the_closed_form():
    """SNR² = (wᵀΔ)²/(σ² wᵀw) for the NPWE template w of the known signal Δ."""
    shape, sigma, n = (33, 33), 1.0, 4000
    delta = _centred_gaussian(shape, 4.0, 0.6)
    w = npwe_template(delta, eye_filter_2d(shape))
    snr_true = float((w * delta).sum() / (sigma * math.sqrt((w * w).sum())))
    assert 1.0 < snr_true < 3.0
    matched = float(math.sqrt((delta * delta).sum()) / sigma)  # the ideal observer's SNR
    assert snr_true < matched  # the eye filter discards part of the signal
    rng = np.random.default_rng(6)
    t0 = _white_outputs(rng, w[None], np.zeros(shape), sigma, n)[:, 0]
    t1 = _white_outputs(rng, w[None], delta, sigma, n)[:, 0]
    assert abs(_snr(t0, t1) - snr_true) <= 4 * _scores_se(snr_true, n)
    direct = linear_decision_variables(w, np.stack([delta, np.zeros(shape)]))
    assert direct[0] == pytest.approx((w * delta).sum()) and direct[1] == 0.0

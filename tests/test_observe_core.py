"""observe() in memory: the same numbers as the run folder, explicit and unequal splits, the
split and the template returned, and float64 images kept in float64."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchstereo import observe
from torchstereo.channels import laguerre_gauss_2d


def spot(shape, amplitude, variance=3.0):
    rows, cols = np.mgrid[: shape[0], : shape[1]]
    centre = [(s - 1) / 2 for s in shape]
    r2 = (rows - centre[0]) ** 2 + (cols - centre[1]) ** 2
    return (amplitude * np.exp(-r2 / (2 * variance))).astype(np.float32)


def classes(rng, n_absent, n_present, shape, amplitude=0.4, dtype=np.float32):
    absent = rng.normal(size=(n_absent, *shape)).astype(dtype)
    present = (rng.normal(size=(n_present, *shape)) + spot(shape, amplitude)).astype(dtype)
    return absent, present


def mann_whitney(t_absent, t_present):
    """The empirical AUC by direct comparison of every pair (ties count one half)."""
    x, y = np.asarray(t_absent)[:, None], np.asarray(t_present)[None, :]
    return float(((y > x) + 0.5 * (y == x)).mean())


def numpy_lg_cho(train, test, channels):
    """A channelized Hotelling observer written with NumPy alone: channel outputs, the pooled
    covariance (M_a + M_p)/(m + n − 2), the template K⁻¹Δ, the test decision variables."""
    u = channels.reshape(len(channels), -1).T
    va, vp = (np.asarray(x, dtype=np.float64).reshape(len(x), -1) @ u for x in train)
    scatter = sum((v - v.mean(0)).T @ (v - v.mean(0)) for v in (va, vp))
    covariance = scatter / (len(va) + len(vp) - 2)
    template = np.linalg.solve(covariance, vp.mean(0) - va.mean(0))
    ta, tp = (np.asarray(x, dtype=np.float64).reshape(len(x), -1) @ u @ template for x in test)
    return template, ta, tp


@pytest.mark.parametrize(
    "keys",
    [
        {},
        {"channels": {"kind": "laguerre_gauss", "n_channels": 4, "width": 3.0}},
        {"split": "resubstitution"},
        {"auc_interval": "bootstrap"},
        {"signal": "spot"},
        {"dtype": np.float64},
    ],
    ids=["pixels", "channels", "resubstitution", "bootstrap", "known-signal", "float64"],
)
def test_in_memory_gives_the_numbers_of_the_run_folder(tmp_path, keys):
    rng = np.random.default_rng(1)
    keys = dict(keys)
    absent, present = classes(rng, 320, 260, (6, 6), dtype=keys.pop("dtype", np.float32))
    if keys.get("signal") == "spot":
        keys["signal"] = spot((6, 6), 0.4)
    memory = observe(absent, present, **keys)
    folder = observe(absent, present, output_dir=tmp_path / "run", **keys)
    assert memory.path is None and folder.path is not None
    for got, stored in ((memory.snr, folder.snr), (memory.decision, folder.decision)):
        assert set(got) == set(stored)
        for key, value in stored.items():
            if isinstance(value, float) and math.isfinite(value):
                assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-300), key
            elif isinstance(value, float):
                assert not math.isfinite(got[key]), key
            else:
                assert got[key] == value, key
    np.testing.assert_allclose(memory.t_absent, folder.t_absent, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(memory.template, folder.template, rtol=1e-12, atol=1e-15)
    for name, positions in folder.split.items():
        np.testing.assert_array_equal(memory.split[name], positions)


def test_explicit_split_gives_the_numpy_lg_cho_auc():
    """Train on one pair of stacks and test on another: the test AUC, decision variables and
    template direction are those of a NumPy LG-CHO on the same sets."""
    rng = np.random.default_rng(2)
    shape = (16, 16)
    train = classes(rng, 600, 600, shape, amplitude=0.25)
    test = classes(rng, 400, 500, shape, amplitude=0.25)
    lg = {"kind": "laguerre_gauss", "n_channels": 5, "width": 5.0}
    r = observe(*train, test=test, channels=lg)
    channels = laguerre_gauss_2d(5, 5.0, shape).numpy()
    template, ta, tp = numpy_lg_cho(train, test, channels)
    assert r.decision["split"] == "given"
    assert r.auc == pytest.approx(mann_whitney(ta, tp), abs=1e-6)
    # the project's template is K⁺Δ on the same pooled covariance: the same vector
    np.testing.assert_allclose(r.template, template, rtol=1e-8)
    np.testing.assert_allclose(r.t_absent, ta, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(r.t_present, tp, rtol=1e-8, atol=1e-8)
    assert len(r.t_absent) == 400 and len(r.t_present) == 500
    np.testing.assert_array_equal(r.split["test_present"], np.arange(500))
    np.testing.assert_array_equal(r.split["train_absent"], np.arange(600))


def test_unequal_classes_train_on_every_image():
    """3,000 + 2,000 training images: each class its own count, and the unbiased SNR² of
    unknown means with m ≠ n (docs/design.md, Statistics 3) computed here from the pixels."""
    rng = np.random.default_rng(3)
    shape = (4, 4)
    train = classes(rng, 3000, 2000, shape, amplitude=0.3)
    test = classes(rng, 50, 70, shape, amplitude=0.3)
    r = observe(*train, test=test)
    assert (r.snr["n_absent"], r.snr["n_present"]) == (3000, 2000)
    x, y = (np.asarray(c, dtype=np.float64).reshape(len(c), -1) for c in train)
    m, n = len(x), len(y)
    delta = y.mean(0) - x.mean(0)
    scatter = (x - x.mean(0)).T @ (x - x.mean(0)) + (y - y.mean(0)).T @ (y - y.mean(0))
    t = delta @ np.linalg.solve(scatter / (m + n - 2), delta)
    p = x.shape[1]
    snr2 = (m + n - p - 3) / (m + n - 2) * t - p * (m + n) / (m * n)
    assert r.snr["snr"] == pytest.approx(math.sqrt(snr2), rel=1e-10)
    assert len(r.t_absent) == 50 and len(r.t_present) == 70


def test_holdout_with_unequal_classes_tests_every_held_out_image():
    rng = np.random.default_rng(4)
    absent, present = classes(rng, 300, 200, (5, 5))
    r = observe(absent, present, test_fraction=0.2)
    assert (r.snr["n_absent"], r.snr["n_present"]) == (240, 160)
    assert (len(r.t_absent), len(r.t_present)) == (60, 40)
    for cls, n in (("absent", 300), ("present", 200)):
        train, test = r.split[f"train_{cls}"], r.split[f"test_{cls}"]
        assert not set(train) & set(test)
        np.testing.assert_array_equal(np.sort(np.concatenate([train, test])), np.arange(n))


def test_the_image_space_template_scores_the_test_images():
    """U w applied to the pixels of a test image is its decision variable; without channels
    the template image is w itself, item shaped."""
    rng = np.random.default_rng(5)
    shape = (12, 12)
    absent, present = classes(rng, 400, 400, shape)
    lg = {"kind": "laguerre_gauss", "n_channels": 3, "width": 4.0}
    r = observe(absent, present, channels=lg)
    assert r.channel_matrix.shape == (144, 3) and r.template_image.shape == shape
    test_absent = absent[r.split["test_absent"]].astype(np.float64)
    scores = test_absent.reshape(len(test_absent), -1) @ r.template_image.reshape(-1)
    np.testing.assert_allclose(scores, r.t_absent, rtol=1e-9, atol=1e-9)
    pixels = observe(absent, present)
    assert pixels.channel_matrix is None
    np.testing.assert_array_equal(pixels.template_image.reshape(-1), pixels.template)


def test_float64_images_keep_their_precision_under_a_large_offset():
    """An offset of 3e7 in float64 images leaves the SNR unchanged; rounded to float32 first,
    the images would lose their noise to the rounding step of 2 at 3e7."""
    rng = np.random.default_rng(6)
    absent, present = classes(rng, 1000, 1000, (4, 4), amplitude=0.5, dtype=np.float64)
    plain = observe(absent, present)
    shifted = observe(absent + 3e7, present + 3e7)
    assert shifted.snr["snr"] == pytest.approx(plain.snr["snr"], rel=1e-6)
    assert shifted.auc == pytest.approx(plain.auc, abs=1e-9)
    rounded = observe((absent + 3e7).astype(np.float32), (present + 3e7).astype(np.float32))
    assert abs(rounded.snr["snr"] - plain.snr["snr"]) > 0.05 * plain.snr["snr"]


def test_split_and_test_arguments_are_checked():
    rng = np.random.default_rng(7)
    absent, present = classes(rng, 40, 40, (3, 3))
    with pytest.raises(ValueError, match="split='given'"):
        observe(absent, present, split="given")
    with pytest.raises(ValueError, match="split='given'"):
        observe(absent, present, test=(absent[:10], present[:10]), split="holdout")
    with pytest.raises(ValueError, match="n_splits must be an integer >= 1"):
        observe(absent, present, n_splits=0)
    with pytest.raises(ValueError, match="n_splits=3 draws random holdout splits"):
        observe(absent, present, n_splits=3, split="resubstitution")
    with pytest.raises(ValueError, match="classes differ in shape"):
        observe(absent, present, test=(absent[:10, :2], present[:10]))


@pytest.mark.parametrize("kind", ["npw", "npwe"])
def test_npw_and_npwe_score_the_test_images_with_the_training_mean_difference(kind):
    """The NPW template is Δ̂, the difference of the training class means; the NPWE one is
    Re F⁻¹[E²·FΔ̂] (computed here with NumPy's FFT). The decision variables are those
    templates applied to the test pixels, up to a positive factor."""
    from torchstereo.channels import eye_filter_2d

    rng = np.random.default_rng(8)
    shape = (15, 15)
    absent, present = classes(rng, 300, 300, shape, amplitude=0.3)
    r = observe(absent, present, observer=kind)
    train = [np.asarray(c, dtype=np.float64)[r.split[f"train_{n}"]]
             for c, n in ((absent, "absent"), (present, "present"))]  # fmt: skip
    delta = train[1].mean(0) - train[0].mean(0)
    template = delta
    if kind == "npwe":
        eye = eye_filter_2d(shape).numpy()
        template = np.real(np.fft.ifft2(eye**2 * np.fft.fft2(delta)))
    t_absent = absent[r.split["test_absent"]].reshape(-1, delta.size) @ template.reshape(-1)
    t_present = present[r.split["test_present"]].reshape(-1, delta.size) @ template.reshape(-1)
    factor = r.t_absent[0] / t_absent[0]
    assert factor > 0
    np.testing.assert_allclose(r.t_absent, factor * t_absent, rtol=1e-9)
    np.testing.assert_allclose(r.t_present, factor * t_present, rtol=1e-9)
    assert r.auc == pytest.approx(mann_whitney(t_absent, t_present), abs=1e-12)
    assert r.snr["p"] == 1
    with pytest.raises(ValueError, match="channels= applies to observer='hotelling' only"):
        observe(absent, present, observer=kind, channels="laguerre_gauss")


def lesion(shape, centre, amplitude, variance=2.0):
    rows, cols = np.mgrid[: shape[0], : shape[1]]
    r2 = (rows - centre[0]) ** 2 + (cols - centre[1]) ** 2
    return amplitude * np.exp(-r2 / (2 * variance))


def test_roi_and_channels_centred_at_an_off_centre_lesion():
    """A lesion at (5, 14) of 24 × 24 images: the ROI and LG channels centred there see it as
    a central lesion does in its own images; the central ROI does not see it at all."""
    rng = np.random.default_rng(9)
    shape, n, lg = (24, 24), 600, {"kind": "laguerre_gauss", "n_channels": 3, "width": 3.0}
    noise = rng.normal(size=(2, n, *shape))
    off = (noise[0], noise[1] + lesion(shape, (5, 14), 0.6))
    central = (noise[0], noise[1] + lesion(shape, (11.5, 11.5), 0.6))
    located = observe(*off, roi=8, center=(5, 14), channels=lg)
    middle = observe(*central, roi=8, channels=lg)
    assert located.template_image.shape == (8, 8)
    assert located.snr["snr"] == pytest.approx(middle.snr["snr"], rel=0.1)
    missed = observe(*off, roi=8, channels=lg)
    assert missed.snr["ci_low"] <= 0.05 < located.snr["ci_low"]
    with pytest.raises(ValueError, match="leaves the 24 x 24 image"):
        observe(*off, roi=8, center=(1, 14))


def test_each_lesion_of_a_truth_mask_is_measured_where_it_is():
    from torchstereo.images import observe_locations

    rng = np.random.default_rng(10)
    shape, n = (20, 20), 500
    mask = np.zeros(shape, dtype=np.int16)
    mask[4:7, 4:7] = 1  # a faint lesion at (5, 5)
    mask[13:16, 12:15] = 2  # a bright one at (14, 13)
    signal = lesion(shape, (5, 5), 0.25) + lesion(shape, (14, 13), 0.8)
    absent, present = rng.normal(size=(n, *shape)), rng.normal(size=(n, *shape)) + signal
    results = observe_locations(absent, present, mask, roi=6)
    assert list(results) == [1, 2]
    assert results[1].auc < results[2].auc
    single = observe(absent, present, roi=6, center=(5.0, 5.0))
    assert results[1].snr["snr"] == single.snr["snr"]
    with pytest.raises(ValueError, match="holds no lesion"):
        observe_locations(absent, present, np.zeros(shape, dtype=int), roi=6)


def test_the_run_folder_keeps_the_channel_matrix_and_the_image_space_template(tmp_path):
    from torchstereo.io.results import read_results

    rng = np.random.default_rng(11)
    absent, present = classes(rng, 300, 300, (10, 10))
    lg = {"kind": "laguerre_gauss", "n_channels": 4, "width": 3.0}
    r = observe(absent, present, channels=lg, output_dir=tmp_path / "run")
    stored = read_results(r.path)
    u, image = stored["channel_matrix"], stored["template_image"]
    assert u.shape == (100, 4) and image.shape == (1, 10, 10)
    np.testing.assert_allclose(image.reshape(-1), u @ stored["template"], rtol=1e-12)
    np.testing.assert_allclose(image[0], r.template_image, rtol=1e-12)
    memory = observe(absent, present, channels=lg)
    np.testing.assert_allclose(memory.channel_matrix, u, rtol=0, atol=0)


def test_a_two_stage_design_is_trained_in_memory_as_in_the_run_folder(tmp_path):
    """msCHO's slice templates are fitted on the first training images before the moments,
    with or without a run folder, and give the same numbers both ways."""
    rng = np.random.default_rng(12)
    absent = rng.normal(size=(300, 4, 8, 8)).astype(np.float32)
    present = (rng.normal(size=(300, 4, 8, 8)) + 0.15).astype(np.float32)
    design = {"layout": "volumes", "channels": {"kind": "mscho_a", "n_train": 100}}
    memory = observe(absent, present, **design)
    folder = observe(absent, present, output_dir=tmp_path / "run", **design)
    assert memory.snr["snr"] == folder.snr["snr"] and memory.auc == folder.auc
    assert memory.snr["p"] == folder.snr["p"] == 4 and 0.5 < memory.auc < 1


def test_the_loop_in_memory_writes_nothing_and_leaves_the_signal_handlers_alone(
    tmp_path, monkeypatch
):
    import signal

    monkeypatch.chdir(tmp_path)
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    seen = []

    monkeypatch.setattr(signal, "signal", lambda number, handler: seen.append(number))
    rng = np.random.default_rng(13)
    r = observe(*classes(rng, 200, 200, (6, 6)))
    assert np.isfinite(r.snr["snr"]) and seen == []  # no handler was set, none restored
    assert list(tmp_path.iterdir()) == []  # no run folder, checkpoint or log
    assert {n: signal.getsignal(n) for n in handlers} == handlers

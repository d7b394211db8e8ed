"""Observers on given images: readers, bad input, and the numbers against independent references."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
import torch
from scipy import special

from torchstereo import compose
from torchstereo.config import ConfigError
from torchstereo.images import ImageStack, UserImages, observe
from torchstereo.io.results import read_results
from torchstereo.runner import run
from torchstereo.volumes.base import Part


def gaussian_pair(rng, n, shape, signal, blur=None):
    """n white (or blurred: correlated) N(0, 1) images of each class, the signal added to the
    present ones; float32 like every image the observers read."""

    def draw():
        noise = rng.standard_normal((n, *shape))
        if blur is not None:
            noise = np.real(np.fft.ifft2(np.fft.fft2(noise) * blur))
        return noise

    return draw().astype(np.float32), (draw() + signal).astype(np.float32)


def spot(shape, amplitude, variance=4.0):
    y, x = np.indices(shape) - (np.array(shape)[:, None, None] - 1) / 2
    return amplitude * np.exp(-(x**2 + y**2) / (2 * variance))


# ------------------------------------------------------------------ readers


@pytest.fixture
def stack():
    return np.random.default_rng(1).normal(size=(6, 5, 7)).astype(np.float32)


def test_stack_readers_agree_with_the_array(tmp_path, stack):
    np.save(tmp_path / "a.npy", stack)
    np.savez(tmp_path / "a.npz", images=stack, other=stack[:1])
    with h5py.File(tmp_path / "a.h5", "w") as f:
        f["group/images"] = stack
    tifffile = pytest.importorskip("tifffile")
    tifffile.imwrite(tmp_path / "a.tif", stack)
    sources = [
        (stack, None),
        (torch.from_numpy(stack), None),
        (tmp_path / "a.npy", None),
        (tmp_path / "a.npz", "images"),
        (tmp_path / "a.h5", "group/images"),
        (tmp_path / "a.tif", None),
    ]
    for source, dataset in sources:
        images = ImageStack(source, dataset=dataset)
        assert (images.n, images.layout, images.shape3) == (6, "images", (1, 5, 7))
        np.testing.assert_array_equal(images.read([4, 0, 4]), stack[[4, 0, 4]][:, None])


def test_folder_of_png_files_in_name_order(tmp_path):
    imageio = pytest.importorskip("imageio")
    values = np.random.default_rng(2).integers(0, 65535, size=(4, 6, 5)).astype(np.uint16)
    for i, image in enumerate(values):
        imageio.v3.imwrite(tmp_path / f"img_{i:03d}.png", image)
    for source in (tmp_path, str(tmp_path / "img_*.png")):
        images = ImageStack(source)
        assert images.n == 4
        np.testing.assert_array_equal(
            images.read([3, 1]), values[[3, 1]][:, None].astype(np.float32)
        )
    colour = np.zeros((6, 5, 3), np.uint8)
    colour[0, 0] = 1
    imageio.v3.imwrite(tmp_path / "img_999.png", colour)
    with pytest.raises(ValueError, match="colour image"):
        ImageStack(tmp_path).read([4])


def test_nifti_volumes_along_t(tmp_path):
    nibabel = pytest.importorskip("nibabel")
    volumes = np.random.default_rng(3).normal(size=(3, 4, 5, 6)).astype(np.float32)  # (t,k,j,i)
    image = nibabel.Nifti1Image(volumes.transpose(3, 2, 1, 0), affine=np.eye(4))
    nibabel.save(image, tmp_path / "v.nii.gz")
    stack = ImageStack(tmp_path / "v.nii.gz", layout="volumes")
    assert stack.item_shape == (4, 5, 6)
    np.testing.assert_allclose(stack.read([2]), volumes[[2]], rtol=1e-6)


# ------------------------------------------------------------------ bad input, before work


def test_bad_input_is_refused_with_one_clear_line(tmp_path, stack):
    ok = stack + np.arange(6, dtype=np.float32)[:, None, None]
    bad_nan = ok.copy()
    bad_nan[4, 2, 3] = np.nan
    bad_inf = ok.copy()
    bad_inf[3, 0, 0] = np.inf
    (tmp_path / "broken.npy").write_bytes(b"not a numpy file")
    cases = [
        (dict(absent=ok, present=ok[:, :4]), "classes differ in shape"),
        (dict(absent=bad_nan, present=ok), "absent images: image 4 holds NaN"),
        (dict(absent=ok, present=bad_inf), "present images: image 3 holds Inf"),
        (dict(absent=np.ones((5, 5, 7)), present=ok), "all 5 images are identical"),
        (dict(absent=ok.astype(np.complex64), present=ok), "complex"),
        (dict(absent=ok, present=ok, layout="views"), 'layout="views" .* needs a stack'),
        (dict(absent=ok[:, None], present=ok[:, None]), 'layout="views" or layout="volumes"'),
        (dict(absent=tmp_path / "broken.npy", present=ok), "broken.npy"),
        (dict(absent=tmp_path / "missing.npy", present=ok), "is not a file"),
        (dict(absent=ok, present=ok, test_fraction=1.5), "test_fraction must lie in"),
        (dict(absent=ok, present=ok, split="jackknife"), "split must be one of"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            observe(**kwargs)


def test_too_few_images_for_the_pixels_is_refused_before_work(tmp_path):
    rng = np.random.default_rng(4)
    absent, present = gaussian_pair(rng, 40, (8, 8), 0.5)  # p = 64 pixels, 20 training images
    with pytest.raises(ConfigError, match="needs at least"):
        observe(absent, present, output_dir=tmp_path / "run")
    assert not (tmp_path / "run" / "results.h5").exists()


# ------------------------------------------------------------------ numbers


@pytest.mark.parametrize("correlated", [False, True])
def test_gaussian_images_of_known_snr(correlated):
    """16×16 Gaussian images with a known Δ and K: the exact SNR interval covers the truth,
    the empirical AUC's interval covers the AUC of the trained template (computed from the
    true Δ and K), and Φ(SNR/√2) lies in that interval."""
    shape, p = (16, 16), 256
    rng = np.random.default_rng(5 + correlated)
    ky, kx = np.meshgrid(*(np.fft.fftfreq(n) for n in shape), indexing="ij")
    blur = np.exp(-2 * np.pi**2 * 1.0 * (kx**2 + ky**2)) if correlated else None
    signal = spot(shape, 0.35 if not correlated else 0.25)
    absent, present = gaussian_pair(rng, 10000, shape, signal, blur)
    if correlated:  # K of the circulant blur: F⁻¹ |B|² F, formed exactly
        basis = np.eye(p).reshape(p, *shape)
        columns = np.real(np.fft.ifft2(np.fft.fft2(basis) * blur**2)).reshape(p, p)
        covariance = columns
    else:
        covariance = np.eye(p)
    delta = signal.reshape(-1)
    snr_true = math.sqrt(delta @ np.linalg.solve(covariance, delta))
    r = observe(absent, present, test_fraction=0.3)
    assert r.snr["ci_low"] < snr_true < r.snr["ci_high"]
    w = r.template
    snr_template = (w @ delta) / math.sqrt(w @ covariance @ w)
    auc_template = special.ndtr(snr_template / math.sqrt(2))
    assert r.decision["ci_low"] < auc_template < r.decision["ci_high"]
    assert r.decision["ci_low"] < special.ndtr(r.snr["snr"] / math.sqrt(2)) < r.decision["ci_high"]
    assert (r.decision["n_absent"], r.decision["n_present"]) == (3000, 3000)
    assert r.decision["split"] == "holdout"


def test_laguerre_gauss_cho_matches_an_independent_numpy_implementation():
    """LG channels u_j(r) = (√2/a)·exp(−π r²/a²)·L_j(2π r²/a²) at pixel centres about the
    image centre; v = Uᵀg; unknown-means Hotelling on v, written here in NumPy."""
    shape, n_channels, width = (24, 24), 5, 7.0
    rng = np.random.default_rng(7)
    absent, present = gaussian_pair(rng, 700, shape, spot(shape, 0.3))
    r = observe(
        absent,
        present,
        channels={"kind": "laguerre_gauss", "n_channels": n_channels, "width": width},
        split="resubstitution",
    )
    y, x = np.indices(shape) - (np.array(shape)[:, None, None] - 1) / 2
    radius2 = x**2 + y**2
    channels = np.stack(
        [
            math.sqrt(2)
            / width
            * np.exp(-math.pi * radius2 / width**2)
            * special.eval_laguerre(j, 2 * math.pi * radius2 / width**2)
            for j in range(n_channels)
        ]
    ).reshape(n_channels, -1)
    v0 = absent.reshape(len(absent), -1).astype(np.float64) @ channels.T
    v1 = present.reshape(len(present), -1).astype(np.float64) @ channels.T
    m, n = len(v0), len(v1)
    delta = v1.mean(0) - v0.mean(0)
    pooled = ((m - 1) * np.cov(v0.T) + (n - 1) * np.cov(v1.T)) / (m + n - 2)
    t = delta @ np.linalg.solve(pooled, delta)
    snr2 = (m + n - n_channels - 3) / (m + n - 2) * t - n_channels * (m + n) / (m * n)
    assert r.snr["snr_biased"] == pytest.approx(math.sqrt(t), rel=1e-10)
    assert r.snr["snr"] == pytest.approx(math.sqrt(snr2), rel=1e-10)
    template = np.linalg.solve(pooled, delta)
    np.testing.assert_allclose(r.template, template, rtol=1e-9)
    np.testing.assert_allclose(r.t_absent, v0 @ template, rtol=1e-9, atol=1e-12)
    auc = np.mean((v1 @ template)[:, None] > (v0 @ template)[None, :])
    assert r.auc == pytest.approx(auc, abs=1e-12)


def test_stereo_pairs_fed_back_give_the_built_in_snr(tmp_path):
    """Stereo pairs rendered by the built-in Stereo_V chain, stored and observed as given
    views, give the built-in run's SNR on the same images."""
    from torchstereo.observer import Observer

    overrides = ["size=12", "n_images=700", "render.beta=30", "signal.amplitude=1.5",
                 "signal.units=data", "tensorboard=false", "progress=false"]  # fmt: skip
    cfg = compose(overrides)
    built_in = read_results(run(cfg, output_dir=tmp_path / "built_in").path, datasets=False)
    chain = Observer.from_config(cfg)
    pairs = {
        cls: chain(range(700), seed=0, cls=cls).reshape(700, 2, 12, 12).numpy()
        for cls in ("absent", "present")
    }
    np.save(tmp_path / "absent.npy", pairs["absent"])
    np.save(tmp_path / "present.npy", pairs["present"])
    r = observe(
        tmp_path / "absent.npy", tmp_path / "present.npy", layout="views", split="resubstitution"
    )
    for key in ("snr", "snr_biased", "ci_low", "ci_high"):
        assert r.snr[key] == pytest.approx(built_in["snr"][key], rel=1e-9)


def test_command_line_run_folder_and_read_back(tmp_path):
    rng = np.random.default_rng(8)
    absent, present = gaussian_pair(rng, 300, (6, 6), spot((6, 6), 0.8))
    np.save(tmp_path / "a.npy", absent)
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f["present"] = present
    overrides = ["experiment=user_images", f"images.absent={tmp_path / 'a.npy'}",
                 f"images.present={tmp_path / 'p.h5'}", "progress=false",
                 "batch_size=64", "images.test_fraction=0.25"]  # fmt: skip
    cfg = compose(overrides)
    out = tmp_path / "run"
    first = run(cfg, output_dir=out)
    stored = read_results(first.path)
    assert stored["attrs"]["observer"] == "User_Images"
    assert stored["snr"]["n_absent"] == stored["snr"]["n_present"] == 225
    assert stored["decision"]["n_absent"] == 75 and stored["decision"]["split"] == "holdout"
    assert len(set(stored["decision/positions_absent"])) == 75
    roc = np.loadtxt(out / "roc.csv", delimiter=",", skiprows=1)
    assert roc[0, :2].tolist() == [0.0, 0.0] and roc[-1, :2].tolist() == [1.0, 1.0]
    assert (out / "tensorboard").is_dir()
    again = run(compose(overrides), output_dir=out)  # a finished run is read back
    assert again.snr["snr"] == first.snr["snr"]
    # another split of the same files is another run
    with pytest.raises(ConfigError, match="another configuration"):
        run(compose([*overrides, "images.split=resubstitution"]), output_dir=out)


def test_holdout_split_is_seeded_disjoint_and_recorded():
    rng = np.random.default_rng(9)
    absent, present = gaussian_pair(rng, 50, (4, 4), 0.1)
    images = UserImages(absent=absent, present=present[:40], test_fraction=0.2, seed=3)
    train, test = images.part("train", "absent").positions, images.part("test", "absent").positions
    assert len(test) == 10 and not set(train) & set(test)
    # each class trains on all of its own training images: 40 absent, 32 present
    assert images.part("train", "absent").size == 40 and images.part("train", "present").size == 32
    assert images.n_per_stream == 40 and images.part("test", "present").size == 8
    again = UserImages(absent=absent, present=present[:40], test_fraction=0.2, seed=3)
    np.testing.assert_array_equal(again.part("test", "absent").positions, test)
    other = UserImages(absent=absent, present=present[:40], test_fraction=0.2, seed=4)
    assert not np.array_equal(other.part("test", "absent").positions, test)


def test_known_signal_uses_the_known_difference_estimator():
    shape = (8, 8)
    rng = np.random.default_rng(10)
    signal = spot(shape, 0.5)
    absent, present = gaussian_pair(rng, 1500, shape, signal)
    snr_true = float(np.linalg.norm(signal))
    for given in (signal, {"kind": "gaussian2d", "amplitude": 0.5, "variance": 4.0}):
        r = observe(absent, present, signal=given, test_fraction=0.2)
        assert r.snr["estimator"] == "known_difference"
        assert r.snr["ci_exact_low"] < snr_true < r.snr["ci_exact_high"]
        # given images are not known to be Gaussian: the influence interval, whose SE ratio
        # sqrt((κ + 2)/2) has SE about 0.25·sqrt(24/1200) = 0.035 on these Gaussian images
        assert r.snr["ci_method"] == "influence"
        assert abs(r.snr["se_ratio"] - 1.0) < 4 * 0.035
    with pytest.raises(ValueError, match="signal must be a finite image"):
        observe(absent, present, signal=np.ones((3, 3)))


@pytest.mark.parametrize(
    "layout, channels",
    [
        ("views", {"kind": "dense_dog", "n_channels": 4, "internal_noise_std": 0.02}),
        ("views", "laguerre_gauss"),
        ("volumes", "vcho"),
        ("volumes", "sscho"),
    ],
)
def test_every_channelized_readout_reads_given_stacks(layout, channels):
    rng = np.random.default_rng(11)
    item = (2, 16, 16) if layout == "views" else (6, 16, 16)
    signal = np.broadcast_to(spot((16, 16), 0.6), item)
    absent, present = gaussian_pair(rng, 300, item, signal)
    r = observe(absent, present, layout=layout, channels=channels)
    assert 0 < r.snr["ci_low"] < r.snr["snr"] < r.snr["ci_high"]
    assert 0.5 < r.auc <= 1.0 and len(r.t_absent) == 150


def test_platisa_designs_need_volumes():
    rng = np.random.default_rng(12)
    absent, present = gaussian_pair(rng, 100, (2, 8, 8), 0.5)
    with pytest.raises(ConfigError, match="slice by slice"):
        observe(absent, present, layout="views", channels="vcho")


def test_an_interrupted_run_resumes_to_the_same_numbers(tmp_path, monkeypatch):
    from torchstereo.runner import RunInterrupted

    rng = np.random.default_rng(13)
    absent, present = gaussian_pair(rng, 400, (5, 5), spot((5, 5), 0.7))
    np.save(tmp_path / "a.npy", absent)
    np.save(tmp_path / "p.npy", present)
    overrides = ["experiment=user_images", f"images.absent={tmp_path / 'a.npy'}",
                 f"images.present={tmp_path / 'p.npy'}", "progress=false", "tensorboard=false",
                 "batch_size=25", "checkpoint_every=1"]  # fmt: skip
    whole = run(compose(overrides), output_dir=tmp_path / "whole")
    sample, calls = Part.sample, []

    def interrupted(self, indices, **kwargs):  # the ninth batch of given images read
        calls.append(self.name)
        if len(calls) == 9:
            raise KeyboardInterrupt
        return sample(self, indices, **kwargs)

    monkeypatch.setattr(Part, "sample", interrupted)
    with pytest.raises(RunInterrupted):
        run(compose(overrides), output_dir=tmp_path / "cut")
    assert (tmp_path / "cut" / "checkpoints").is_dir()
    monkeypatch.setattr(Part, "sample", sample)
    resumed = run(compose(overrides), output_dir=tmp_path / "cut")
    assert resumed.snr == whole.snr
    a, b = read_results(whole.path), read_results(resumed.path)
    np.testing.assert_array_equal(a["decision/t_present"], b["decision/t_present"])


def test_a_stack_larger_than_its_blocks_is_never_read_whole(tmp_path, monkeypatch):
    import tracemalloc

    values = np.random.default_rng(14).normal(size=(2000, 32, 32)).astype(np.float32)  # 8 MB
    np.save(tmp_path / "big.npy", values)
    monkeypatch.setattr(ImageStack, "CHUNK_BYTES", 2**20)
    tracemalloc.start()
    stack = ImageStack(tmp_path / "big.npy")
    mean = stack.scan()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # the scan sums each block in its float32 (pairwise): error below log2(n)·ε₃₂·mean|x|
    bound = np.log2(values.size) * np.finfo(np.float32).eps * np.abs(values).mean()
    assert mean == pytest.approx(float(values.astype(np.float64).mean()), abs=bound)
    assert peak < 4 * 2**20 * 3  # a few 1-MB blocks, not 8 MB


def test_command_line_known_signal(tmp_path):
    rng = np.random.default_rng(15)
    signal = spot((6, 6), 0.6)
    absent, present = gaussian_pair(rng, 400, (6, 6), signal)
    for name, values in (("a", absent), ("p", present), ("s", signal)):
        np.save(tmp_path / f"{name}.npy", values)
    overrides = ["experiment=user_images", f"images.absent={tmp_path / 'a.npy'}",
                 f"images.present={tmp_path / 'p.npy'}", f"images.signal={tmp_path / 's.npy'}",
                 "progress=false", "tensorboard=false"]  # fmt: skip
    with pytest.raises(ConfigError, match="add estimator=known_difference"):
        run(compose(overrides), output_dir=tmp_path / "run")
    result = run(compose([*overrides, "estimator=known_difference"]), output_dir=tmp_path / "run")
    snr_true = float(np.linalg.norm(signal))
    assert result.snr["estimator"] == "known_difference"
    assert result.snr["ci_low"] < snr_true < result.snr["ci_high"]


def test_report_tabulates_and_draws_the_roc_of_given_images(tmp_path):
    import csv

    from torchstereo.report import report

    rng = np.random.default_rng(16)
    absent, present = gaussian_pair(rng, 300, (8, 8), spot((8, 8), 0.5))
    for channels in (None, "laguerre_gauss"):
        name = channels or "pixels"
        observe(absent, present, channels=channels, output_dir=tmp_path / "runs" / name)
    written = report(tmp_path / "runs", tmp_path / "report")
    assert tmp_path / "report" / "roc.png" in written
    with open(tmp_path / "report" / "summary.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 and {row["split"] for row in rows} == {"holdout"}
    for row in rows:
        assert float(row["auc_ci_low"]) < float(row["auc"]) < float(row["auc_ci_high"])


def test_a_known_signal_given_as_values_is_part_of_the_run_identity(tmp_path):
    rng = np.random.default_rng(17)
    signal = spot((6, 6), 0.5)
    absent, present = gaussian_pair(rng, 300, (6, 6), signal)
    observe(absent, present, signal=signal, output_dir=tmp_path / "run")
    again = observe(absent, present, signal=signal, output_dir=tmp_path / "run")  # read back
    assert again.snr["estimator"] == "known_difference"
    with pytest.raises(ConfigError, match="another configuration"):
        observe(absent, present, signal=2 * signal, output_dir=tmp_path / "run")


def test_a_folder_whose_name_holds_glob_characters_is_that_folder(tmp_path, caplog):
    """``scan[1]/absent`` is the folder of that name, not the pattern that matches
    ``scan1/absent``; a path that does not exist is a pattern, and its matches are logged."""
    imageio = pytest.importorskip("imageio")
    from torchstereo.images import ImageStack

    for folder, value in (("scan[1]", 10), ("scan1", 200)):
        (tmp_path / folder).mkdir()
        for i in range(3):
            imageio.v3.imwrite(tmp_path / folder / f"img_{i}.png", np.full((4, 4), value, np.uint8))
    literal = ImageStack(str(tmp_path / "scan[1]"))
    assert literal.n == 3 and float(literal.read([0]).max()) == 10
    with caplog.at_level("INFO", logger="torchstereo"):
        pattern = ImageStack(str(tmp_path / "scan1" / "img_[01].png"))
    assert pattern.n == 2 and float(pattern.read([0]).max()) == 200
    assert any("matches 2 PNG/TIFF files" in r.getMessage() for r in caplog.records)


def test_observe_refuses_settings_it_would_ignore_or_truncate():
    """Overrides of keys observe() sets itself, fractional seeds and batch sizes, and the same
    images for both classes are refused in one line instead of silently changed."""
    from torchstereo.config import ConfigError

    rng = np.random.default_rng(3)
    absent, present = gaussian_pair(rng, 200, (4, 4), 0.3)
    for overrides, argument in ((["seed=5"], "seed="), (["n_images=50"], "n_images="),
                                (["images.split=resubstitution"], "absent/present")):  # fmt: skip
        with pytest.raises(ConfigError, match=f"set by observe\\(\\)'s own argument \\({argument}"):
            observe(absent, present, overrides=overrides)
    for name, value in (("seed", 1.7), ("batch_size", 1.9), ("n_images", 0), ("seed", True)):
        with pytest.raises(ConfigError, match=f"{name} must be an integer"):
            observe(absent, present, **{name: value})
    with pytest.raises(ConfigError, match="the same images"):
        observe(absent, absent)
    with pytest.raises(ConfigError, match="the same images"):
        observe(absent, absent[:])  # a view of the same memory
    assert observe(absent, present, seed=np.int64(2), batch_size=100.0).snr["snr"] > 0

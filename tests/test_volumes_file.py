"""User volumes read from files as a background (torchstereo.volumes.from_file)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from torchstereo.volumes import Background
from torchstereo.volumes.from_file import FileVolumes

SHAPE = (3, 4, 5)


@pytest.fixture
def stack():
    return np.random.default_rng(0).normal(size=(6, *SHAPE)).astype(np.float32)


def _write_layouts(tmp_path, stack):
    """Every supported layout holding the same 6 volumes; returns (kwargs, label) pairs."""
    np.save(tmp_path / "stack.npy", stack)
    np.savez(tmp_path / "one.npz", vols=stack)
    np.savez(tmp_path / "many.npz", vols=stack, other=np.zeros(3))
    with h5py.File(tmp_path / "stack.h5", "w") as f:
        f["volumes"] = stack
    with h5py.File(tmp_path / "nested.hdf5", "w") as f:
        f["data/volumes"] = stack
        f["meta"] = np.zeros(2)
    with h5py.File(tmp_path / "group.h5", "w") as f:
        for i, v in enumerate(stack):
            f[f"cases/vol{i:03d}"] = v
    with h5py.File(tmp_path / "root.hdf", "w") as f:
        for i, v in enumerate(stack):
            f[f"v{i}"] = v
    return [
        ({"path": tmp_path / "stack.npy"}, "npy 4D"),
        ({"path": tmp_path / "one.npz"}, "npz single array"),
        ({"path": tmp_path / "many.npz", "dataset": "vols"}, "npz named array"),
        ({"path": tmp_path / "stack.h5"}, "h5 only dataset"),
        ({"path": tmp_path / "nested.hdf5", "dataset": "data/volumes"}, "h5 named dataset"),
        ({"path": tmp_path / "group.h5", "dataset": "cases"}, "h5 group of volumes"),
        ({"path": tmp_path / "root.hdf"}, "h5 root of volumes"),
    ]


def test_every_layout_returns_the_stored_volumes(tmp_path, stack):
    for kwargs, label in _write_layouts(tmp_path, stack):
        bg = FileVolumes(size=SHAPE, **kwargs)
        assert bg.shape == SHAPE and bg.n_volumes == 6 and bg.n_per_stream == 3, label
        out = bg.sample([2, 0, 0], seed=123)
        assert out.dtype == torch.float32 and out.shape == (3, *SHAPE), label
        np.testing.assert_array_equal(out.numpy(), stack[[2, 0, 0]], err_msg=label)
        # stream 1 (signal-present class) reads the second, disjoint half of the file
        np.testing.assert_array_equal(bg.sample(range(3), 0, stream=1).numpy(), stack[3:], label)
        one = FileVolumes(streams=1, **kwargs)
        np.testing.assert_array_equal(
            one.sample(torch.tensor([5, 1]), 0, stream=0).numpy(), stack[[5, 1]], label
        )


def test_single_volume_layouts(tmp_path, stack):
    np.save(tmp_path / "one.npy", stack[4])
    with h5py.File(tmp_path / "one.h5", "w") as f:
        f["vol"] = stack[4]
    for path in (tmp_path / "one.npy", tmp_path / "one.h5"):
        bg = FileVolumes(path=path, streams=1)
        assert bg.n_volumes == 1 and bg.shape == SHAPE
        np.testing.assert_array_equal(bg.sample([0, 0], 0).numpy(), stack[[4, 4]])
        with pytest.raises(ValueError, match="too few for streams=2"):
            FileVolumes(path=path)
        with pytest.raises(ValueError, match="at least two"):
            bg.covariance([0, 1])


def test_nifti_axes(tmp_path, stack):
    nibabel = pytest.importorskip("nibabel")
    # NIfTI stores (i, j, k[, t]) = (x, y, z[, t]); volumes come back as (z, y, x).
    series = stack.transpose(3, 2, 1, 0)  # (x, y, z, t)
    nibabel.save(nibabel.Nifti1Image(series, np.eye(4)), tmp_path / "series.nii.gz")
    nibabel.save(nibabel.Nifti1Image(series[..., 1], np.eye(4)), tmp_path / "one.nii")
    bg = FileVolumes(path=tmp_path / "series.nii.gz", size=SHAPE)
    np.testing.assert_array_equal(bg.sample([1, 2], 0, stream=1).numpy(), stack[[4, 5]])
    one = FileVolumes(path=tmp_path / "one.nii", streams=1)
    np.testing.assert_array_equal(one.sample([0], 0).numpy(), stack[[1]])


def test_wrong_shapes_raise_naming_file_and_shape(tmp_path, stack):
    path = tmp_path / "stack.npy"
    np.save(path, stack)
    with pytest.raises(ValueError, match=r"stack\.npy.*\(3, 4, 5\).*expects \(3, 4, 6\)"):
        FileVolumes(path=path, size=(3, 4, 6))
    with pytest.raises(ValueError, match=r"stack\.npy.*expects \(8, 8, 8\)"):
        FileVolumes(path=path, size=8)
    for bad in (np.zeros((4, 5)), np.zeros((2, 2, 3, 4, 5))):
        np.save(tmp_path / "bad.npy", bad)
        with pytest.raises(ValueError, match=r"bad\.npy.*\(N, D, H, W\) or \(D, H, W\)"):
            FileVolumes(path=tmp_path / "bad.npy")
    with h5py.File(tmp_path / "mixed.h5", "w") as f:
        f["a"] = np.zeros(SHAPE)
        f["b"] = np.zeros((2, 2, 2))
    with pytest.raises(ValueError, match=r"mixed\.h5.*one shape"):
        FileVolumes(path=tmp_path / "mixed.h5")
    with pytest.raises(ValueError, match="no dataset or group 'nope'"):
        FileVolumes(path=tmp_path / "mixed.h5", dataset="nope")
    np.savez(tmp_path / "two.npz", a=stack, b=stack)
    with pytest.raises(ValueError, match=r"arrays in the file: \['a', 'b'\]"):
        FileVolumes(path=tmp_path / "two.npz")
    (tmp_path / "x.txt").write_text("1")
    with pytest.raises(ValueError, match="unsupported file type"):
        FileVolumes(path=tmp_path / "x.txt")
    with pytest.raises(ValueError, match="not a file"):
        FileVolumes(path=tmp_path / "missing.npy")


def test_indices_beyond_the_file_raise(tmp_path, stack):
    np.save(tmp_path / "stack.npy", stack)
    bg = FileVolumes(path=tmp_path / "stack.npy")
    with pytest.raises(ValueError, match=r"holds 6 volume\(s\), 3 per stream.*\[0, 2\]"):
        bg.sample([0, 3], 0)
    with pytest.raises(ValueError, match="non-negative"):
        bg.sample([-1], 0)
    with pytest.raises(ValueError, match="stream must be < streams=2"):
        bg.sample([0], 0, stream=2)
    with pytest.raises(ValueError, match="seed"):
        bg.sample([0], -1)
    assert bg.sample([], 0).shape == (0, *SHAPE)
    nan = stack.copy()
    nan[4, 0, 0, 0] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    with pytest.raises(ValueError, match=r"volume 4 \(file position\) holds NaN"):
        FileVolumes(path=tmp_path / "nan.npy")  # refused by the scan, before any work
    with pytest.raises(ValueError, match="stream must be < streams=2"):
        bg.sample([], 0, stream=2)  # an empty batch is checked too


def test_file_volumes_are_a_finite_background(tmp_path, stack):
    np.save(tmp_path / "stack.npy", stack)
    bg = FileVolumes(path=tmp_path / "stack.npy", streams=3)
    assert isinstance(bg, Background)
    assert (bg.streams, bg.n_per_stream) == (3, 2) and len(bg) == 2
    assert bg.white_variance is None and not bg.has_analytic_covariance
    assert bg.shape == SHAPE and bg.numel == 60
    assert "streams=3" in repr(bg) and "stack.npy" in repr(bg)
    one = FileVolumes(path=tmp_path / "stack.npy", streams=1)
    assert (one.streams, one.n_per_stream) == (1, 6)
    np.testing.assert_array_equal(bg.file_indices([1, 0], stream=2), [5, 4])
    with pytest.raises(ValueError, match="stream must be < streams=3"):
        bg.file_indices([0], stream=3)


@pytest.mark.parametrize("standardize", [False, True])
def test_file_volumes_sample_into_out_buffer(tmp_path, stack, standardize):
    np.save(tmp_path / "stack.npy", stack)
    bg = FileVolumes(path=tmp_path / "stack.npy", standardize=standardize)
    out = torch.full((3, *SHAPE), float("nan"))
    result = bg.sample([2, 0, 2], 0, stream=1, out=out)
    assert result.data_ptr() == out.data_ptr()
    assert torch.equal(out, bg.sample([2, 0, 2], 0, stream=1))
    if not standardize:
        np.testing.assert_array_equal(out.numpy(), stack[[5, 3, 5]])
    empty = torch.empty(0, *SHAPE)
    assert bg.sample([], out=empty) is empty
    for bad in (
        torch.empty(2, *SHAPE),
        torch.empty(3, *SHAPE, dtype=torch.float64),
        torch.empty(3, *SHAPE[::-1]).transpose(1, 3),
    ):
        with pytest.raises(ValueError, match="out"):
            bg.sample([2, 0, 2], 0, out=bad)


def test_empirical_moments(tmp_path, stack):
    np.save(tmp_path / "stack.npy", stack)
    bg = FileVolumes(path=tmp_path / "stack.npy")
    assert not bg.has_analytic_covariance
    assert bg.mean_value() == pytest.approx(float(stack.astype(np.float64).mean()), rel=1e-12)
    voxels = torch.tensor([0, 7, 59, 7])
    flat = stack.reshape(6, -1).astype(np.float64)[:, voxels.numpy()]
    cov = bg.covariance(voxels)
    assert cov.dtype == torch.float64 and cov.shape == (4, 4)
    np.testing.assert_allclose(cov.numpy(), np.cov(flat, rowvar=False), rtol=1e-12)
    with pytest.raises(ValueError, match=r"\[0, 59\]"):
        bg.covariance([60])
    np.testing.assert_allclose(bg.mean(voxels).numpy(), flat.mean(0), rtol=1e-12)
    assert bg.numel == 60
    std = FileVolumes(path=tmp_path / "stack.npy", standardize=True)
    all_data = torch.cat([std.sample(range(3), 0, stream=s) for s in (0, 1)]).double()
    assert abs(float(all_data.mean())) < 1e-6 and abs(float(all_data.std()) - 1.0) < 1e-6
    assert abs(std.mean_value()) < 1e-12
    np.testing.assert_allclose(
        std.covariance(voxels).numpy(),
        np.cov(flat, rowvar=False) / stack.astype(np.float64).var(ddof=1),
        rtol=1e-10,
    )


def test_save_volumes_round_trip_and_errors(tmp_path):
    from torchstereo.volumes import WhiteNoise, save_volumes

    white = WhiteNoise(size=(3, 4, 5))
    path = save_volumes(tmp_path / "white.h5", white, 11, seed=3, batch_size=4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["white.h5"]  # no partial file left
    stored = FileVolumes(path=path, streams=1)
    assert stored.n_volumes == 11
    torch.testing.assert_close(stored.sample(range(11)), white.sample(range(11), 3), rtol=0, atol=0)
    values = white.sample(range(11), 3).double()
    assert stored.mean_value() == pytest.approx(float(values.mean()), abs=1e-6)
    assert stored.std_value() == pytest.approx(float(values.std()), rel=1e-6)
    assert FileVolumes(path=path, standardize=True).std_value() == pytest.approx(1.0)
    with h5py.File(path) as f:
        assert f["volumes"].attrs["background"] == "WhiteNoise" and f["volumes"].attrs["seed"] == 3
    with pytest.raises(ValueError, match="n_volumes"):
        save_volumes(tmp_path / "x.h5", white, 0)
    with pytest.raises(ValueError, match="batch_size"):
        save_volumes(tmp_path / "x.h5", white, 2, batch_size=0)
    with pytest.raises(ValueError, match="path must end"):
        save_volumes(tmp_path / "x.npy", white, 2)


def test_volumes_command_line_writes_a_file_the_run_reads(tmp_path):
    import subprocess
    import sys

    from torchstereo.config import compose
    from torchstereo.runner import run

    out = tmp_path / "lumpy.h5"
    cmd = [sys.executable, "-m", "torchstereo.volumes", str(out), "--background", "lumpy",
           "--n", "400", "size=16"]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True)
    bad = subprocess.run([*cmd[:3], str(tmp_path / "x.txt"), "--n", "2"], capture_output=True)
    assert bad.returncode == 2 and b"path must end" in bad.stderr
    overrides = ["experiment=user_volumes", f"background.path={out}", "size=16", "n_images=200"]
    cfg = compose([*overrides, "progress=false", "tensorboard=false", "log_every=0"])
    result = run(cfg, output_dir=tmp_path / "run")
    assert result["p"] == 20 and result["n_absent"] == result["n_present"] == 200
    assert result["ci_low"] < result["snr"] < result["ci_high"]

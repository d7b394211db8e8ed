"""Hostile and careless input files: each case gives the right number or one clear line
naming the file and the reason, and touches no file outside the test's folder.

The checkpoint key lives in the test's own cache folder (``XDG_CACHE_HOME``), never the user's.
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from torchstereo import compose, run
from torchstereo.config import ConfigError
from torchstereo.engine.schedule import Schedule
from torchstereo.io import checkpoint, load_checkpoint, save_checkpoint
from torchstereo.io.checkpoint import CHECKPOINT_VERSION, checkpoint_path, key_path

FAST = ["experiment=stereo_v_white", "size=8", "n_images=200", "batch_size=50",
        "checkpoint_every=1", "progress=false", "tensorboard=false", "log_every=0"]  # fmt: skip
STOP_AT = 3  # of the 4 steps of FAST: the checkpoint left behind holds steps 0-2


@pytest.fixture(autouse=True, scope="module")
def _module_cache(tmp_path_factory):
    """The checkpoint key of the module's shared runs in a folder of the test session."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(autouse=True)
def _own_cache(_module_cache, tmp_path, monkeypatch):
    """The checkpoint key of each test in its own folder."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


class _Stop(Exception):
    """Ends a run in the middle, as a kill would (the last checkpoint stays behind)."""


_INDICES = Schedule.indices


def _steps(monkeypatch, stop_at: int | None = None, at_step=None) -> list[int]:
    """Record the steps a run processes (stop it at ``stop_at``; call ``at_step(step)``)."""
    seen: list[int] = []
    original = _INDICES  # not an earlier patch of the same test

    def indices(self, step, rank):
        if step == stop_at:
            raise _Stop
        if at_step is not None:
            at_step(step)
        seen.append(step)
        return original(self, step, rank)

    monkeypatch.setattr(Schedule, "indices", indices)
    return seen


def _warnings(caplog, text: str) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "torchstereo" and r.levelno == logging.WARNING and text in r.getMessage()
    ]


def _one_line(error: pytest.ExceptionInfo, path) -> str:
    text = str(error.value)
    assert "\n" not in text and str(path) in text, text
    return text


# ==========================================================================================
# Checkpoints and plans signed with this user's key (torchstereo.io.checkpoint)
# ==========================================================================================


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> float:
    """The SNR of FAST run without interruption."""
    return run(compose(FAST), output_dir=tmp_path_factory.mktemp("reference"))["snr"]


def _interrupted(out: Path, monkeypatch) -> Path:
    """Run FAST into ``out`` and stop it at STOP_AT; the checkpoint it leaves."""
    with monkeypatch.context() as patch:
        _steps(patch, stop_at=STOP_AT)
        with pytest.raises(_Stop):
            run(compose(FAST), output_dir=out)
    return checkpoint_path(out, 0)


def _plain_sha256(version, fingerprint, state) -> str:
    """The checksum anyone can recompute: SHA-256 over the checkpoint's content, no key."""
    h = hashlib.sha256(b"torchstereo-checkpoint\0")
    checkpoint._digest({"version": version, "fingerprint": fingerprint, "state": state}, h)
    return h.hexdigest()


def test_the_key_is_created_once_private_to_the_user(tmp_path):
    path = key_path()
    assert path == tmp_path / "cache" / "torchstereo" / "checkpoint.key"
    save_checkpoint(tmp_path / "a.pt", {"x": 1}, fingerprint="f")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and path.stat().st_size == 32
    key = path.read_bytes()
    save_checkpoint(tmp_path / "b.pt", {"x": 2}, fingerprint="f")
    assert path.read_bytes() == key  # created on first use only
    assert load_checkpoint(tmp_path / "b.pt", fingerprint="f") == {"x": 2}
    assert not [p for p in path.parent.iterdir() if p.name != path.name]  # no temporaries


def test_a_forged_checkpoint_restarts_with_the_right_number(
    tmp_path, monkeypatch, caplog, reference
):
    """The state edited and its checksum recomputed as the format is public: SHA-256 of the
    content. Without a key the forged moments resume (another SNR); with it the run restarts
    from zero with one warning and gives the uninterrupted SNR."""
    path = _interrupted(tmp_path, monkeypatch)
    payload = torch.load(path, weights_only=True)
    present = payload["state"]["accumulators"]["present/run"]
    present["mean"] = present["mean"] * 2  # a stronger signal than the images hold
    payload["checksum"] = _plain_sha256(CHECKPOINT_VERSION, payload["fingerprint"],
                                        payload["state"])  # fmt: skip
    torch.save(payload, path)
    seen = _steps(monkeypatch)
    with caplog.at_level(logging.INFO, logger="torchstereo"):
        result = run(compose(FAST), output_dir=tmp_path)
    assert seen == [0, 1, 2, 3]  # from zero, not from the forged state
    assert result["snr"] == reference
    (line,) = _warnings(caplog, str(path))
    assert "does not verify" in line and "restarts from zero" in line and "\n" not in line


def test_a_checkpoint_of_another_user_restarts(tmp_path, monkeypatch, caplog, reference):
    path = _interrupted(tmp_path / "run", monkeypatch)  # signed with this test's key
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "other-user"))
    seen = _steps(monkeypatch)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        assert run(compose(FAST), output_dir=tmp_path / "run")["snr"] == reference
    assert seen == [0, 1, 2, 3]
    (line,) = _warnings(caplog, str(path))
    assert "another key" in line and "\n" not in line
    # the control: under the key that wrote it, the same kind of checkpoint resumes
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    path = _interrupted(tmp_path / "again", monkeypatch)
    seen = _steps(monkeypatch)
    assert run(compose(FAST), output_dir=tmp_path / "again")["snr"] == reference
    assert seen == [STOP_AT]


@pytest.mark.parametrize("kind", ["link", "readable", "short"])
def test_a_key_file_that_is_not_private_is_not_used(tmp_path, caplog, kind):
    path = key_path()
    path.parent.mkdir(parents=True)
    if kind == "link":
        target = tmp_path / "elsewhere.key"
        target.write_bytes(b"k" * 32)
        path.symlink_to(target)
    else:
        path.write_bytes(b"k" * (32 if kind == "readable" else 5))
        path.chmod(0o644 if kind == "readable" else 0o600)
    forged = {"x": 1}
    torch.save({"version": CHECKPOINT_VERSION, "fingerprint": "f", "state": forged,
                "checksum": "0" * 64}, tmp_path / "c.pt")  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        save_checkpoint(tmp_path / "own.pt", {"x": 2}, fingerprint="f")
        assert load_checkpoint(tmp_path / "own.pt", fingerprint="f") == {"x": 2}  # this process
    (line,) = _warnings(caplog, "cannot keep the checkpoint key")
    assert "\n" not in line
    if kind == "link":
        assert (tmp_path / "elsewhere.key").read_bytes() == b"k" * 32  # untouched


def test_a_forged_cached_plan_is_rebuilt(tmp_path, monkeypatch, caplog):
    from torchstereo.render import plan_cache
    from torchstereo.render.plan import build_plan
    from torchstereo.render.rig import Rig

    rig = Rig(n_cameras=2, beta=30.0, size=6, projection="perspective")
    built = []

    def build():
        built.append(1)
        return build_plan(rig)

    monkeypatch.setattr(plan_cache, "MIN_BUILD_SECONDS", 0.0)
    folder = tmp_path / "plans"
    args = dict(kind="rays", interpolation="exact", samples_per_voxel=1)
    good = plan_cache.cached_plan(build, folder, rig, **args)
    (path,) = folder.glob("*.plan.pt")
    payload = torch.load(path, weights_only=True)
    payload["state"]["length"] = payload["state"]["length"] * 0.5  # half the path lengths
    payload["checksum"] = _plain_sha256(CHECKPOINT_VERSION, payload["fingerprint"],
                                        payload["state"])  # fmt: skip
    torch.save(payload, path)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        again = plan_cache.cached_plan(build, folder, rig, **args)
    assert len(built) == 2  # rebuilt, not read back
    assert torch.equal(again.length, good.length)
    (line,) = _warnings(caplog, str(path))
    assert "does not verify" in line


# ==========================================================================================
# HDF5 files that read other files (torchstereo.volumes.from_file, torchstereo.images.stacks)
# ==========================================================================================


def _volumes(seed: int = 0, n: int = 8) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 2, 3, 3)).astype(np.float32)


def _foreign_files(tmp_path) -> dict[str, tuple[Path, str, str]]:
    """HDF5 files whose dataset reads another file: (file, dataset, reason in the message)."""
    source = tmp_path / "source.h5"
    with h5py.File(source, "w") as f:
        f["vol"] = _volumes()
    out = {}
    layout = h5py.VirtualLayout(shape=(8, 2, 3, 3), dtype="f4")
    layout[:] = h5py.VirtualSource(str(source), "vol", shape=(8, 2, 3, 3))
    with h5py.File(tmp_path / "virtual.h5", "w") as f:
        f.create_virtual_dataset("vol", layout)
    out["virtual"] = (tmp_path / "virtual.h5", "vol", "virtual dataset")
    text = tmp_path / "passwd.txt"  # any file of the host, read as voxels
    text.write_bytes(b"root:x:0:0:root:/root:/bin/bash\n" * 5)
    with h5py.File(tmp_path / "external.h5", "w") as f:
        f.create_dataset("vol", shape=(4, 2, 2, 2), dtype="u1", external=[(str(text), 0, 32)])
    out["external storage"] = (tmp_path / "external.h5", "vol", "external storage")
    with h5py.File(tmp_path / "link.h5", "w") as f:
        f["vol"] = h5py.ExternalLink(str(source), "/vol")
    out["external link"] = (tmp_path / "link.h5", "vol", "external link")
    with h5py.File(tmp_path / "root_link.h5", "w") as f:  # the only member of the root
        f["vol"] = h5py.ExternalLink(str(source), "/vol")
    out["external link, no dataset named"] = (tmp_path / "root_link.h5", None, "external link")
    with h5py.File(tmp_path / "group_link.h5", "w") as f:  # a group on the way
        f["data"] = h5py.ExternalLink(str(source), "/")
    out["external group"] = (tmp_path / "group_link.h5", "data/vol", "external link")
    return out


@pytest.mark.parametrize(
    "case",
    ["virtual", "external storage", "external link", "external link, no dataset named",
     "external group"],
)  # fmt: skip
def test_an_hdf5_dataset_that_reads_other_files_is_refused(tmp_path, case):
    from torchstereo.images.stacks import ImageStack
    from torchstereo.volumes.from_file import FileVolumes

    path, dataset, reason = _foreign_files(tmp_path)[case]
    before = {p: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match=f"reads other files \\({reason}\\); copy the data") as e:
        FileVolumes(path=path, dataset=dataset)
    _one_line(e, path)
    with pytest.raises(ValueError, match=f"reads other files \\({reason}\\)") as e:
        ImageStack(path, dataset=dataset, layout="views")
    _one_line(e, path)
    assert {p: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_the_same_data_copied_into_the_file_is_read(tmp_path):
    from torchstereo.volumes.from_file import FileVolumes

    with h5py.File(tmp_path / "copy.h5", "w") as f:
        f["vol"] = _volumes()
    volumes = FileVolumes(path=tmp_path / "copy.h5", dataset="vol", streams=1)
    np.testing.assert_array_equal(volumes.sample(range(8)).numpy(), _volumes())


# ==========================================================================================
# Files edited during a run, or in a gap a sampled fingerprint does not read
# ==========================================================================================

VOLUME_RUN = ["experiment=user_volumes", "size=8", "n_images=200", "batch_size=50",
              "checkpoint_every=1", "progress=false", "tensorboard=false", "log_every=0",
              "background.standardize=false"]  # fmt: skip


def _edit_in_place(path: Path, offset: int) -> None:
    """Change one byte of ``path`` at ``offset`` in place and set its modification time back."""
    info = path.stat()
    with open(path, "r+b") as handle:
        handle.seek(offset)
        byte = handle.read(1)
        handle.seek(offset)
        handle.write(bytes([byte[0] ^ 0x40]))
    os.utime(path, ns=(info.st_atime_ns, info.st_mtime_ns))


def _volume_file(tmp_path) -> Path:
    path = tmp_path / "volumes.npy"
    np.save(path, np.random.default_rng(5).normal(size=(400, 8, 8, 8)).astype(np.float32))
    return path


def test_a_volume_file_edited_during_a_run_is_refused_and_nothing_is_written(tmp_path, monkeypatch):
    path = _volume_file(tmp_path)
    overrides = [*VOLUME_RUN, f"background.path={path}"]
    whole = run(compose(overrides), output_dir=tmp_path / "whole")["snr"]
    original = path.read_bytes()
    edit_at = path.stat().st_size - 4 * 512 * 100 + 1  # volume 300: read after step 1

    def edit(step):
        if step == 2:
            _edit_in_place(path, edit_at)

    seen = _steps(monkeypatch, at_step=edit)
    with pytest.raises(ConfigError, match="changed during the run") as e:
        run(compose(overrides), output_dir=tmp_path / "cut")
    _one_line(e, path)
    assert seen == [0, 1, 2]  # stopped at the first checkpoint after the edit
    assert not (tmp_path / "cut" / "results.h5").exists()
    saved = torch.load(checkpoint_path(tmp_path / "cut", 0), weights_only=True)
    assert saved["state"]["next_step"] == 2  # the checkpoint before the edit is the last one
    path.write_bytes(original)  # the file as it was: the rerun resumes to the same number
    seen = _steps(monkeypatch)
    assert run(compose(overrides), output_dir=tmp_path / "cut")["snr"] == whole
    assert seen == [2, 3]


def test_given_images_edited_during_a_run_are_refused(tmp_path, monkeypatch):
    from torchstereo.images.observe import observe

    rng = np.random.default_rng(6)
    absent = rng.normal(size=(200, 6, 6)).astype(np.float32)
    np.save(tmp_path / "a.npy", absent)
    np.save(tmp_path / "p.npy", absent[::-1] + 0.3)
    edits = []

    def edit(step):
        if not edits:
            edits.append(step)
            _edit_in_place(tmp_path / "p.npy", (tmp_path / "p.npy").stat().st_size - 7)

    _steps(monkeypatch, at_step=edit)
    with pytest.raises(ConfigError, match=r"p\.npy changed during the run") as e:
        observe(tmp_path / "a.npy", tmp_path / "p.npy", batch_size=20,
                output_dir=tmp_path / "run")  # fmt: skip
    _one_line(e, tmp_path / "p.npy")
    assert edits and not (tmp_path / "run" / "results.h5").exists()


def test_a_touched_but_unchanged_file_is_not_refused(tmp_path):
    from torchstereo.volumes.from_file import FileVolumes

    path = _volume_file(tmp_path)
    volumes = FileVolumes(path=path)
    first = volumes.content_fingerprint
    os.utime(path)  # a new time stamp, the same bytes
    volumes.verify_unchanged()
    assert volumes.content_fingerprint == first


def _gap(size: int) -> int:
    """An offset of a file of ``size`` bytes that the sampled fingerprint does not read: half
    way between two of its blocks."""
    from torchstereo.io import files

    last = size - files.BLOCK_BYTES
    spacing = last / (files.SAMPLED_BLOCKS + 1)
    return round(10.5 * spacing)


def test_an_edit_between_the_sampled_blocks_of_a_large_file_changes_its_fingerprint(
    tmp_path, monkeypatch
):
    """A file above FULL_HASH_BYTES (made small here) was fingerprinted by sampled blocks and its
    modification time: an edit between the blocks, with the time set back, read back stale."""
    from torchstereo.io import files
    from torchstereo.volumes.from_file import FileVolumes

    monkeypatch.setattr(files, "FULL_HASH_BYTES", 4096)
    monkeypatch.setattr(files, "BLOCK_BYTES", 16)
    path = _volume_file(tmp_path)
    overrides = [*VOLUME_RUN, f"background.path={path}"]
    run(compose(overrides), output_dir=tmp_path / "run")
    first = FileVolumes(path=path).content_fingerprint
    assert (
        first
        == hashlib.sha256(
            b"torchstereo-file\0full"
            + path.stat().st_size.to_bytes(8, "little")
            + path.read_bytes()
        ).hexdigest()
    )  # the whole file
    _edit_in_place(path, _gap(path.stat().st_size))
    assert FileVolumes(path=path).content_fingerprint != first
    with pytest.raises(ConfigError, match="holds a finished run of another configuration or of "
                       "other input data"):  # fmt: skip
        run(compose(overrides), output_dir=tmp_path / "run")  # not the stale result


# ==========================================================================================
# Complex pages, tensors numpy cannot hold, sizes from headers, odd members and entries
# ==========================================================================================


def _tiff(path: Path, pages: list[np.ndarray], **kwargs) -> Path:
    import tifffile

    for number, page in enumerate(pages):
        tifffile.imwrite(path, page, append=number > 0, **kwargs)
    return path


def test_a_complex_tiff_page_after_real_ones_is_refused(tmp_path):
    from torchstereo.images.stacks import ImageStack

    rng = np.random.default_rng(7)
    pages = [rng.normal(size=(6, 6)).astype(np.complex64) for _ in range(4)]
    pages = [p.real.copy() if i != 2 else p + 1j for i, p in enumerate(pages)]
    path = _tiff(tmp_path / "stack.tif", pages)
    with pytest.raises(ValueError, match=r"page 2: the images are complex \(complex64\)") as e:
        ImageStack(path)
    _one_line(e, path)


def test_a_complex_file_later_in_a_folder_is_refused_when_read(tmp_path):
    from torchstereo.images.stacks import ImageStack

    rng = np.random.default_rng(8)
    for number in range(5):
        image = rng.normal(size=(6, 6)).astype(np.float32)
        image = image + 1j * image if number == 3 else image
        _tiff(tmp_path / f"img{number}.tif", [image])
    stack = ImageStack(tmp_path)  # the first file is real
    with pytest.raises(ValueError, match=r"img3\.tif: page 0: the images are complex") as e:
        stack.scan()
    _one_line(e, tmp_path / "img3.tif")


def test_bfloat16_images_give_the_numbers_of_their_float32_values(tmp_path):
    from torchstereo.images.observe import observe

    generator = torch.Generator().manual_seed(9)
    absent = torch.randn(300, 6, 6, generator=generator).bfloat16()
    present = (torch.randn(300, 6, 6, generator=generator) + 0.3).bfloat16()
    as_bf16 = observe(absent, present)
    exact = observe(absent.float().numpy(), present.float().numpy())  # every bf16 is a float32
    assert as_bf16.snr["snr"] == exact.snr["snr"] and as_bf16.auc == exact.auc


@pytest.mark.parametrize("layout", ["coo", "csr"])
@pytest.mark.filterwarnings("ignore:Sparse CSR tensor support is in beta")
def test_a_sparse_tensor_is_read_as_its_dense_values(layout):
    from torchstereo.images.stacks import ImageStack

    dense = torch.zeros(5, 6, 6)
    dense[torch.arange(5), torch.arange(5), 2] = torch.arange(1.0, 6.0)
    sparse = dense.to_sparse() if layout == "coo" else dense.to_sparse_csr()  # (5, 6, 6)
    stack = ImageStack(sparse)
    np.testing.assert_array_equal(stack.read(range(5)).reshape(5, 6, 6), dense.numpy())


def test_a_meta_tensor_is_refused_in_one_line():
    from torchstereo.images.observe import observe

    meta = torch.empty(50, 6, 6, device="meta")
    with pytest.raises(ConfigError, match=r"meta tensor \(50, 6, 6\): it holds no values") as e:
        observe(meta, torch.zeros(50, 6, 6))
    assert "\n" not in str(e.value)


def _small_budget(monkeypatch, nbytes: float) -> None:
    from torchstereo import resources

    monkeypatch.setattr(resources, "default_budget", lambda: float(nbytes))


def _peak_bytes(call) -> int:
    import tracemalloc

    tracemalloc.start()
    try:
        call()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak


def test_an_npz_larger_inside_than_the_memory_is_refused_from_its_header(tmp_path, monkeypatch):
    """64 MB of zeros compress to about 64 kB; the header says so before anything is read."""
    from torchstereo.images.stacks import ImageStack
    from torchstereo.volumes.from_file import FileVolumes

    path = tmp_path / "bomb.npz"
    np.savez_compressed(path, images=np.zeros((4, 2048, 2048), np.float32))
    assert path.stat().st_size < 2**20
    _small_budget(monkeypatch, 32e6)
    for make in (lambda: ImageStack(path), lambda: FileVolumes(path=path)):
        caught = []

        def attempt(make=make, caught=caught):
            with pytest.raises(ValueError, match=r"array 'images' \(4, 2048, 2048\) float32 "
                               r"\(read whole.*needs 0\.0671 GB") as e:  # fmt: skip
                make()
            caught.append(e)

        assert _peak_bytes(attempt) < 2**20  # refused before the 64 MB are allocated
        _one_line(caught[0], path)
    np.savez_compressed(tmp_path / "small.npz", images=np.zeros((4, 64, 64), np.float32) + 1)
    assert ImageStack(tmp_path / "small.npz").n == 4  # the control: the same budget reads it


def test_a_tiff_page_larger_than_the_memory_is_refused_from_its_header(tmp_path, monkeypatch):
    from torchstereo.images.stacks import ImageStack

    path = _tiff(tmp_path / "bomb.tif", [np.zeros((2048, 2048), np.uint8)] * 2,
                 compression="zlib")  # fmt: skip
    assert path.stat().st_size < 2**20
    _small_budget(monkeypatch, 32e6)
    caught = []

    def attempt():
        with pytest.raises(ValueError, match=r"one page \(2048, 2048\) needs 0\.151 GB") as e:
            ImageStack(path)
        caught.append(e)

    assert _peak_bytes(attempt) < 2**20  # not one page decoded
    _one_line(caught[0], path)


def test_a_tiff_of_pages_of_different_shapes_is_refused_in_one_line(tmp_path):
    from torchstereo.images.stacks import ImageStack

    pages = [np.ones((5, 6), np.float32), np.ones((5, 6), np.float32), np.ones((7, 8), np.float32)]
    path = _tiff(tmp_path / "mixed.tif", pages)
    with pytest.raises(ValueError, match=r"page 2 has shape \(7, 8\), page 0 \(5, 6\)") as e:
        ImageStack(path)
    _one_line(e, path)
    folder = tmp_path / "views"  # a folder of view sets: one file's pages differ
    folder.mkdir()
    _tiff(folder / "a.tif", pages[:2])
    _tiff(folder / "b.tif", pages)
    with pytest.raises(ValueError, match=r"b\.tif: page 2 has shape \(7, 8\)") as e:
        ImageStack(folder, layout="views").scan()
    _one_line(e, folder / "b.tif")


def test_an_npz_member_that_is_not_an_array_is_refused_in_one_line(tmp_path):
    import zipfile

    from torchstereo.images.stacks import ImageStack
    from torchstereo.volumes.from_file import FileVolumes

    path = tmp_path / "notes.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("notes.txt", "not an array\n")
    for make in (lambda: ImageStack(path), lambda: FileVolumes(path=path),
                 lambda: ImageStack(path, dataset="notes.txt")):  # fmt: skip
        with pytest.raises(ValueError, match=r"member 'notes\.txt' is not a NumPy array") as e:
            make()
        _one_line(e, path)
    path.write_bytes(b"PK\x03\x04 not a zip file")
    with pytest.raises(ValueError, match=r"not a readable \.npz file") as e:
        FileVolumes(path=path)
    _one_line(e, path)


def _png(path: Path, values: np.ndarray) -> None:
    import imageio

    imageio.v3.imwrite(path, values)


def test_entries_of_a_folder_that_are_not_files_are_skipped_with_a_warning(tmp_path, caplog):
    """A folder named c.png and a FIFO named d.png: neither opened (a FIFO blocks forever)."""
    import threading

    from torchstereo.images.stacks import ImageStack

    rng = np.random.default_rng(10)
    images = rng.integers(0, 255, size=(4, 5, 5), dtype=np.uint8)
    for name, image in zip("abef", images):
        _png(tmp_path / f"{name}.png", image)
    (tmp_path / "c.png").mkdir()
    os.mkfifo(tmp_path / "d.png")
    found = {}

    def read():
        with caplog.at_level(logging.WARNING, logger="torchstereo"):
            stack = ImageStack(tmp_path)
            found["values"] = stack.read(range(stack.n))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout=60)
    if reader.is_alive():  # blocked on the FIFO: let it go before failing
        fd = os.open(tmp_path / "d.png", os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        pytest.fail("reading the folder opened the FIFO d.png")
    np.testing.assert_array_equal(found["values"].reshape(4, 5, 5), images)
    (line,) = _warnings(caplog, str(tmp_path))
    assert "skipping 2 entries that are not a regular file" in line and "c.png, d.png" in line


def test_a_png_beyond_the_decompression_bomb_limit_is_one_line(tmp_path, monkeypatch):
    from PIL import Image

    from torchstereo.images.stacks import ImageStack

    for name in "ab":
        _png(tmp_path / f"{name}.png", np.zeros((64, 64), np.uint8))
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)  # 4096 pixels: twice over, an error
    with pytest.raises(ValueError, match=r"a\.png: Pillow refuses it as a possible "
                       "decompression bomb") as e:  # fmt: skip
        ImageStack(tmp_path)
    _one_line(e, tmp_path / "a.png")


def test_a_png_larger_than_the_memory_is_refused_from_its_header(tmp_path, monkeypatch):
    from torchstereo.images.stacks import ImageStack

    for name in "ab":
        _png(tmp_path / f"{name}.png", np.zeros((1024, 1024), np.uint8))
    _small_budget(monkeypatch, 8e6)
    with pytest.raises(ValueError, match=r"a\.png: the image \(1024, 1024\) needs 0\.0377 GB") as e:
        ImageStack(tmp_path)
    _one_line(e, tmp_path / "a.png")


def test_an_npz_too_large_for_the_run_is_refused_before_it_is_read(tmp_path):
    """A compressed .npz of 1,000 images of 128² (65 MB inside, a few kB on disk) fits the
    machine but not the run (p = 16,384): the refusal comes from the headers, before the
    members are decompressed."""
    import tracemalloc

    from torchstereo import observe

    zeros = np.zeros((1000, 128, 128), dtype=np.float32)
    for name in ("absent", "present"):
        np.savez_compressed(tmp_path / f"{name}.npz", images=zeros)
    tracemalloc.start()
    with pytest.raises(ValueError) as error:
        observe(tmp_path / "absent.npz", tmp_path / "present.npz")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "p = 16384" in str(error.value) or "16384" in str(error.value)
    assert peak < 20e6, peak  # nothing of the 2 × 65 MB was read

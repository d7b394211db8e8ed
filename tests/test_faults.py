"""Faults a run must survive or refuse clearly: a wrong number with exit code 0 is the worst
outcome. Each test asserts either the correct number or one clear error."""

from __future__ import annotations

import errno
import logging
import os
import pickle
import signal
import subprocess
import sys
import time
import warnings
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from torchstereo import compose, run
from torchstereo.config import ConfigError
from torchstereo.engine.grid import build_points
from torchstereo.engine.lock import LOCK_NAME, RunFolderBusyError, RunFolderLock
from torchstereo.engine.memory import check_memory_budget
from torchstereo.engine.schedule import Schedule
from torchstereo.engine.state import StreamState
from torchstereo.io import (
    DiskFullError,
    _atomic,
    file_fingerprint,
    files,
    load_checkpoint,
    read_results,
    remove_checkpoints,
    save_checkpoint,
    write_results,
)
from torchstereo.io._atomic import atomic_path, atomic_write, disk_full
from torchstereo.io.checkpoint import checkpoint_path
from torchstereo.settings import RunSettings
from torchstereo.volumes.from_file import FileVolumes

# ==========================================================================================
# Run-folder files: checkpoints, results.h5, temporary files, file modes, input data
# (torchstereo.io, torchstereo.volumes.from_file)
# ==========================================================================================

FAST = ["experiment=stereo_v_white", "size=8", "n_images=200", "batch_size=50",
        "checkpoint_every=1", "progress=false", "tensorboard=false", "log_every=0"]  # fmt: skip
STOP_AT = 3  # of the 4 steps of FAST: the checkpoint left behind holds steps 0-2


class _Stop(Exception):
    """Ends a run in the middle, as a kill would (the last checkpoint stays behind)."""


class _Planted:
    """Unpickling this creates the file ``marker``: code a checkpoint must never run."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _steps(monkeypatch, stop_at: int | None = None) -> list[int]:
    """Record the steps a run processes (and stop it at ``stop_at``)."""
    seen: list[int] = []
    original = Schedule.indices

    def indices(self, step, rank):
        if step == stop_at:
            raise _Stop
        seen.append(step)
        return original(self, step, rank)

    monkeypatch.setattr(Schedule, "indices", indices)
    return seen


def _no_temporaries(folder: Path) -> bool:
    return not [p for p in folder.rglob("*") if p.name.endswith(".tmp")]


def _one_line_warnings(caplog, path: Path) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "torchstereo" and r.levelno == logging.WARNING and str(path) in r.getMessage()
    ]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> float:
    """The SNR of FAST run without interruption."""
    return run(compose(FAST), output_dir=tmp_path_factory.mktemp("reference"))["snr"]


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory) -> bytes:
    """The bytes of the checkpoint that FAST leaves when it stops at step STOP_AT."""
    out = tmp_path_factory.mktemp("interrupted")
    with pytest.MonkeyPatch.context() as patch:
        _steps(patch, stop_at=STOP_AT)
        with pytest.raises(_Stop):
            run(compose(FAST), output_dir=out)
    return checkpoint_path(out, 0).read_bytes()


def _stored_tensor_offset(data: bytes) -> tuple[int, int]:
    """(offset, length) in a torch.save file of its largest stored tensor's bytes."""
    import io

    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        info = max(archive.infolist(), key=lambda i: i.file_size)
    header = data[info.header_offset : info.header_offset + 30]
    name, extra = int.from_bytes(header[26:28], "little"), int.from_bytes(header[28:30], "little")
    return info.header_offset + 30 + name + extra, info.file_size


def _damage(kind: str, good: bytes, path: Path, marker: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "flipped":
        offset, length = _stored_tensor_offset(good)
        data = bytearray(good)
        side = round((length / 8) ** 0.5)  # the largest tensor: a p × p float64 scatter
        diagonal = (side // 2) * (side + 1)  # a variance: every estimator reads it
        data[offset + 8 * diagonal + 6] ^= 0x10  # a high mantissa bit
        path.write_bytes(bytes(data))
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "pickle":
        path.write_bytes(pickle.dumps(_Planted(marker)))
    elif kind == "torch_pickle":
        state = torch.load(path.with_name("good.pt"), weights_only=True)
        state["state"]["timing"] = _Planted(marker)
        torch.save(state, path)
    elif kind == "checksum":
        state = torch.load(path.with_name("good.pt"), weights_only=True)
        state["state"]["next_step"] = 1  # plausible, but not what was saved
        torch.save(state, path)
    else:
        raise AssertionError(kind)


DAMAGE = ["flipped", "truncated", "empty", "garbage", "pickle", "torch_pickle", "checksum"]


def test_an_intact_checkpoint_resumes(tmp_path, monkeypatch, reference, interrupted):
    # The control for the damage tests below: the same checkpoint, undamaged, is resumed.
    checkpoint_path(tmp_path, 0).parent.mkdir()
    checkpoint_path(tmp_path, 0).write_bytes(interrupted)
    seen = _steps(monkeypatch)
    assert run(compose(FAST), output_dir=tmp_path)["snr"] == reference
    assert seen == [STOP_AT]


@pytest.mark.parametrize("kind", DAMAGE)
def test_damaged_checkpoint_restarts_from_zero_with_the_right_number(
    kind, tmp_path, monkeypatch, caplog, reference, interrupted
):
    path, marker = checkpoint_path(tmp_path, 0), tmp_path / "planted-code-ran"
    path.parent.mkdir()
    path.with_name("good.pt").write_bytes(interrupted)
    _damage(kind, interrupted, path, marker)
    path.with_name("good.pt").unlink()
    seen = _steps(monkeypatch)
    with caplog.at_level(logging.INFO, logger="torchstereo"):
        result = run(compose(FAST), output_dir=tmp_path)
    assert result["snr"] == reference  # without the checks "flipped" gives another number
    assert seen == [0, 1, 2, 3]  # from zero, never from the damaged state
    assert not marker.exists()  # the planted pickle never ran
    (line,) = _one_line_warnings(caplog, path)
    assert "restarts from zero" in line and "\n" not in line


def test_damaged_checkpoint_is_reported_and_never_loaded(tmp_path, caplog, interrupted):
    path, marker = tmp_path / "rank0.pt", tmp_path / "planted-code-ran"
    path.with_name("good.pt").write_bytes(interrupted)
    for kind in DAMAGE:
        _damage(kind, interrupted, path, marker)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="torchstereo"):
            assert load_checkpoint(path, fingerprint="any") is None, kind
        (line,) = _one_line_warnings(caplog, path)
        assert "restarts from zero" in line and "\n" not in line, kind
    assert not marker.exists()
    old = {"version": 1, "fingerprint": "f", "state": {"next_step": 3}}  # no checksum
    torch.save(old, path)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        assert load_checkpoint(path, fingerprint="f") is None
    assert "format version 1" in _one_line_warnings(caplog, path)[0]
    assert load_checkpoint(tmp_path / "missing.pt", fingerprint="f") is None


def test_a_bad_batch_checked_late_stops_the_run_before_its_checkpoint(
    tmp_path, monkeypatch, reference
):
    """Off the CPU the moments refuse a bad batch when they are next read (no host copy per
    batch). Forced here on the CPU: a NaN in step 2 stops the run at step 2's checkpoint with
    one error naming the batch, the checkpoint of steps 0-1 stays, and once the fault is gone
    the rerun resumes from it and gives the right number."""
    from torchstereo.observer import Observer
    from torchstereo.stats.moments import CovarianceAccumulator

    monkeypatch.setattr(
        CovarianceAccumulator,
        "_no_bad_batch",
        lambda self: torch.full((), -1, dtype=torch.int64, device=self.device),
    )
    readout = Observer.readout

    def spoilt(self, shown, indices, seed, cls):
        data = readout(self, shown, indices, seed, cls)
        if int(indices[0]) == 100 and cls == "present":
            data = data.clone()
            data[7, 3] = float("nan")
        return data

    monkeypatch.setattr(Observer, "readout", spoilt)
    with pytest.raises(ValueError, match=r"the batch from image 100 of this accumulator .*NaN"):
        run(compose(FAST), output_dir=tmp_path)
    saved = torch.load(checkpoint_path(tmp_path, 0), weights_only=True)
    assert saved["state"]["next_step"] == 2  # steps 0-1: the bad step never reached a file
    monkeypatch.setattr(Observer, "readout", readout)
    seen = _steps(monkeypatch)
    assert run(compose(FAST), output_dir=tmp_path)["snr"] == reference
    assert seen == [2, 3]


def test_checkpoint_round_trips_the_engine_state_as_plain_data(tmp_path):
    state = StreamState.create({"absent": 3, "present": 3}, device=torch.device("cpu"),
                               max_bytes=10**6, paired_blocks=True, points=("a",))  # fmt: skip
    rng = torch.Generator().manual_seed(0)
    for acc in (*state.accumulators.values(), *state.blocks.values()):
        acc.update(torch.randn(7, 3, generator=rng))
    state.history["snr"].append(1.5)
    state.block_record["a"]["n_images"].append(50)
    state.samples["absent"] = torch.randn(2, 2, 4, 4, generator=rng)
    state.timing["render_s"] = np.float64(0.25)  # stored as a plain float
    state.next_step = 3
    path = tmp_path / "checkpoints" / "rank0.pt"
    save_checkpoint(path, state.state_dict(), fingerprint="fp")
    payload = torch.load(path, weights_only=True)  # plain data only
    assert set(payload) == {"version", "fingerprint", "state", "checksum"}
    loaded = load_checkpoint(path, fingerprint="fp")
    assert load_checkpoint(path, fingerprint="other") is None
    fresh = StreamState.create({"absent": 3, "present": 3}, device=torch.device("cpu"),
                               max_bytes=10**6, paired_blocks=True, points=("a",))  # fmt: skip
    fresh.load_state_dict(loaded)
    assert fresh.next_step == 3 and fresh.history == state.history
    assert fresh.block_record == state.block_record and fresh.timing == state.timing
    assert torch.equal(fresh.samples["absent"], state.samples["absent"])
    for name, acc in state.accumulators.items():
        assert acc.n == fresh.accumulators[name].n
        assert torch.equal(acc.scatter, fresh.accumulators[name].scatter)
    with pytest.raises(
        TypeError, match=r"checkpoint state /bad is a \w*Path: a checkpoint stores only"
    ):
        save_checkpoint(path, {"bad": Path("x")}, fingerprint="fp")
    assert load_checkpoint(path, fingerprint="fp") is not None  # the failed save left it


def _fail_writes(monkeypatch, when) -> list[int]:
    """Make the ``n``-th plain write of a run folder file fail with ENOSPC once ``when(n,
    data)``, after half of it went to disk (a real full disk stops mid-file)."""
    calls: list[int] = []
    original = _atomic._write_all

    def write_all(fd, data):
        calls.append(len(data))
        if when(len(calls), data):
            original(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        original(fd, data)

    monkeypatch.setattr(_atomic, "_write_all", write_all)
    return calls


def test_disk_full_at_a_checkpoint_is_one_clear_error_and_a_rerun_resumes(
    tmp_path, monkeypatch, reference
):
    _fail_writes(monkeypatch, lambda n, data: n == 3)  # the third checkpoint
    with pytest.raises(DiskFullError) as caught:
        run(compose(FAST), output_dir=tmp_path)
    message = str(caught.value)
    path = checkpoint_path(tmp_path, 0)
    assert str(path) in message and "disk is full" in message and "\n" not in message
    assert isinstance(caught.value, OSError) and caught.value.errno == errno.ENOSPC
    assert torch.load(path, weights_only=True)["state"]["next_step"] == 2  # the previous one
    assert _no_temporaries(tmp_path) and not (tmp_path / "results.h5").exists()
    monkeypatch.undo()
    seen = _steps(monkeypatch)
    assert run(compose(FAST), output_dir=tmp_path)["snr"] == reference
    assert seen == [2, 3]


def test_disk_full_at_the_results_write_is_one_clear_error_and_a_rerun_resumes(
    tmp_path, monkeypatch, reference
):
    _fail_writes(monkeypatch, lambda n, data: bytes(data[:4]) == b"\x89HDF")
    with pytest.raises(DiskFullError) as caught:
        run(compose(FAST), output_dir=tmp_path)
    message = str(caught.value)
    assert str(tmp_path / "results.h5") in message and "disk is full" in message
    assert "\n" not in message
    assert not (tmp_path / "results.h5").exists() and _no_temporaries(tmp_path)
    assert checkpoint_path(tmp_path, 0).is_file()  # every image is accumulated there
    monkeypatch.undo()
    seen = _steps(monkeypatch)
    assert run(compose(FAST), output_dir=tmp_path)["snr"] == reference
    assert seen == []  # nothing recomputed


def test_disk_full_replaces_nothing(tmp_path, monkeypatch):
    target = tmp_path / "results.h5"
    write_results(target, root_attrs={"a": 1}, snr={"snr": 2.0}, datasets={}, timing={})
    before = target.read_bytes()
    for code in (errno.ENOSPC, errno.EDQUOT):

        def full(fd, data, code=code):
            raise OSError(code, os.strerror(code))

        monkeypatch.setattr(_atomic, "_write_all", full)
        with pytest.raises(DiskFullError, match=r"cannot write .*results\.h5: the disk is full"):
            write_results(target, root_attrs={"a": 2}, snr={"snr": 3.0}, datasets={}, timing={})
        assert target.read_bytes() == before and _no_temporaries(tmp_path)
    monkeypatch.undo()
    assert read_results(target)["snr"]["snr"] == 2.0
    # Other errors pass through unchanged.
    with pytest.raises(PermissionError), atomic_path(target):
        raise PermissionError(errno.EACCES, "denied")
    assert target.read_bytes() == before and _no_temporaries(tmp_path)


_FULL_AFTER = """
import errno, io, os, sys
from torchstereo.volumes import WhiteNoise, from_file

class Full(io.FileIO):  # the disk fills up after 64 KiB
    def write(self, data):
        if self.tell() + memoryview(data).nbytes > 2**16:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)

from_file.open = lambda path, mode: Full(path, mode.replace("b", ""))
try:
    from_file.save_volumes(sys.argv[1], WhiteNoise(size=16), 200)
except OSError as err:
    print(type(err).__name__, err)
"""


def test_disk_full_while_saving_volumes_is_one_clear_error(tmp_path):
    # HDF5 that fails to write its file crashes the process at exit: run it in its own.
    import subprocess
    import sys

    target = tmp_path / "volumes.h5"
    done = subprocess.run([sys.executable, "-c", _FULL_AFTER, str(target)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"DiskFullError {DiskFullError(target)}"
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_torch_and_hdf5_short_writes_are_recognised_as_a_full_disk(tmp_path):
    short = RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 40")
    assert isinstance(disk_full(short, tmp_path / "x.pt"), DiskFullError)
    assert disk_full(RuntimeError("something else"), tmp_path / "x.pt") is None
    assert disk_full(OSError(errno.EACCES, "denied"), tmp_path / "x.pt") is None
    hdf5 = OSError("Can't write data (file write failed: ..., errno = 28, error message = ...)")
    assert isinstance(disk_full(hdf5, tmp_path / "x.h5"), DiskFullError)
    too_large = RuntimeError("unable to extend file properly, errno = 27, 'File too large'")
    assert disk_full(too_large, tmp_path / "x.h5") is None  # a named other cause is kept
    error = disk_full(OSError(errno.EDQUOT, os.strerror(errno.EDQUOT)), tmp_path / "x.pt")
    assert "quota" in str(error) and pickle.loads(pickle.dumps(error)).path == error.path
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full to fill")
    target = tmp_path / "x.pt"
    with pytest.raises(DiskFullError, match=r"x\.pt: the disk is full"), atomic_path(target):
        torch.save(torch.zeros(2**16), "/dev/full")  # a real ENOSPC under torch.save
    assert not target.exists() and _no_temporaries(tmp_path)


def _left_by_a_kill(*paths: Path) -> None:
    past = time.time() - 3600  # before this process started
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"half a file")
        os.utime(path, (past, past))


def test_stale_temporaries_of_the_same_file_are_removed(tmp_path, reference):
    stale = tmp_path / ".results.h5.k1lled00.tmp"
    kept = [
        tmp_path / ".other.h5.k1lled00.tmp",  # another target: another writer's business
        tmp_path / ".results.h5.notours.tmp",  # not this helper's name
    ]
    _left_by_a_kill(stale, *kept)
    live = tmp_path / ".results.h5.l1ve0000.tmp"  # newer than this process: perhaps live
    live.write_bytes(b"being written")
    assert run(compose(FAST), output_dir=tmp_path)["snr"] == reference
    assert not stale.exists() and all(path.exists() for path in kept) and live.exists()
    # Ranks write their checkpoints side by side: each removes only its own leftovers.
    folder = tmp_path / "checkpoints"
    _left_by_a_kill(folder / ".rank0.pt.x7_9abcd.tmp", folder / ".rank1.pt.x7_9abcd.tmp")
    save_checkpoint(folder / "rank0.pt", {"next_step": 1}, fingerprint="f")
    assert sorted(p.name for p in folder.iterdir()) == [".rank1.pt.x7_9abcd.tmp", "rank0.pt"]


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_files_get_the_mode_of_the_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        write_results(tmp_path / "results.h5", root_attrs={}, snr={}, datasets={}, timing={})
        save_checkpoint(checkpoint_path(tmp_path, 0), {"next_step": 1}, fingerprint="f")
        atomic_write(tmp_path / "plain.bin", b"data")
    finally:
        os.umask(previous)
    for name in ("results.h5", "checkpoints/rank0.pt", "plain.bin"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask, name
    assert (tmp_path / "checkpoints").stat().st_mode & 0o777 == 0o777 & ~umask


def test_a_run_folder_is_readable_by_the_group(tmp_path):
    previous = os.umask(0o002)
    try:
        run(compose(FAST), output_dir=tmp_path)
    finally:
        os.umask(previous)
    assert (tmp_path / "results.h5").stat().st_mode & 0o777 == 0o664


def test_remove_checkpoints(tmp_path):
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    for name in ("rank0.pt", "train-rank0.pt", ".rank1.pt.abcd1234.tmp"):
        (folder / name).write_bytes(b"x")
    (folder / "notes.txt").write_text("mine")
    assert len(remove_checkpoints(tmp_path)) == 3
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]  # others' files are kept
    (folder / "notes.txt").unlink()
    (folder / "rank0.pt").write_bytes(b"x")
    remove_checkpoints(tmp_path)
    assert not folder.exists() and remove_checkpoints(tmp_path) == []


# ------------------------------------------------------------------------- input data


def test_content_fingerprint_follows_the_content(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    data, other = rng.normal(size=(2, 4, 2, 3, 3)).astype(np.float32)
    path = tmp_path / "swap.npy"
    np.save(path, data)
    volumes = FileVolumes(path=path)
    first = volumes.content_fingerprint
    assert first == file_fingerprint(path) and len(first) == 64
    np.save(tmp_path / "new.npy", other)
    os.replace(tmp_path / "new.npy", path)  # other data under the same path
    assert file_fingerprint(path) != first
    assert FileVolumes(path=path).content_fingerprint != first
    np.save(tmp_path / "copy.npy", data)  # the same data elsewhere, with another time stamp
    assert file_fingerprint(tmp_path / "copy.npy") == first
    # A large file is sampled: its header, blocks, size and time stamp all count.
    monkeypatch.setattr(files, "FULL_HASH_BYTES", 256)
    monkeypatch.setattr(files, "BLOCK_BYTES", 16)
    big = tmp_path / "big.npy"
    np.save(big, data)
    sampled = file_fingerprint(big)
    raw = bytearray(big.read_bytes())
    raw[10] ^= 1  # in the header
    big.write_bytes(bytes(raw))
    assert file_fingerprint(big) != sampled
    stamp = big.stat().st_mtime_ns
    os.utime(big, ns=(stamp, stamp + 10**9))
    changed = file_fingerprint(big)
    assert changed != sampled and file_fingerprint(big) == changed


def test_standardising_reads_the_file_once_with_sound_moments(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    data = (1e6 + rng.normal(size=(70, 3, 4, 5))).astype(np.float32)  # a large offset
    path = tmp_path / "offset.npy"
    np.save(path, data)
    read = []
    original = FileVolumes._chunks

    def counting(self):
        for positions, block in original(self):
            read.extend(positions.tolist())
            yield positions, block

    monkeypatch.setattr(FileVolumes, "_chunks", counting)
    monkeypatch.setattr(FileVolumes, "_scanned", {})
    monkeypatch.setattr(FileVolumes, "CHUNK_BYTES", 8 * 60 * 7)  # blocks of 7 volumes, merged
    volumes = FileVolumes(path=path, standardize=True)
    assert sorted(read) == list(range(70))  # one pass over the volumes
    exact = data.astype(np.float64)
    assert volumes._grand_moments()[0] == pytest.approx(exact.mean(), rel=1e-14)
    assert volumes._grand_moments()[1] == pytest.approx(exact.std(ddof=1), rel=1e-10)
    assert volumes.std_value() == pytest.approx(1.0, rel=1e-12)
    FileVolumes(path=path, standardize=True)
    assert len(read) == 70  # an unchanged file is not scanned again


def _bad_files(tmp_path) -> dict[str, tuple[Path, str]]:
    rng = np.random.default_rng(2)
    good = rng.normal(size=(6, 2, 3, 3)).astype(np.float32)
    out = {}
    for name, value, index, message in (
        ("nan", np.nan, 3, r"volume 3 \(file position\) holds NaN;"),
        ("inf", -np.inf, 5, r"volume 5 \(file position\) holds Inf;"),
    ):
        data = good.copy()
        data[index, 1, 2, 0] = value
        np.save(tmp_path / f"{name}.npy", data)
        out[name] = (tmp_path / f"{name}.npy", message)
    wide = good.astype(np.float64)
    wide[1, 0, 0, 0] = 1e39  # finite in the file, Inf as float32
    np.save(tmp_path / "wide.npy", wide)
    out["wide"] = (tmp_path / "wide.npy", r"volume 1 .*Inf \(or values beyond the float32")
    np.save(tmp_path / "constant.npy", np.full((6, 2, 3, 3), 0.1, np.float32))
    out["constant"] = (tmp_path / "constant.npy", r"constant .*equals 0\.1\): zero variance")
    np.save(tmp_path / "complex.npy", (good + 1j * good).astype(np.complex128))
    out["complex"] = (tmp_path / "complex.npy", r"complex \(complex128\)")
    with h5py.File(tmp_path / "complex.h5", "w") as handle:
        handle["volumes"] = (good + 1j * good).astype(np.complex64)
    out["complex_h5"] = (tmp_path / "complex.h5", r"complex \(complex64\)")
    return out


@pytest.mark.parametrize("standardize", [False, True])
def test_bad_user_data_are_refused_before_any_work(tmp_path, standardize):
    for name, (path, message) in _bad_files(tmp_path).items():
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # refused, not cast with a warning
            with pytest.raises(ValueError, match=message) as caught:
                FileVolumes(path=path, standardize=standardize)
        assert str(caught.value).startswith(str(path)), name
        assert "\n" not in str(caught.value), name


def test_bad_user_data_stop_a_run_with_one_clear_error(tmp_path):
    path = tmp_path / "constant.npy"
    np.save(path, np.full((8, 8, 8, 8), 0.1, np.float32))
    cfg = compose([*FAST[1:], "experiment=user_volumes", f"background.path={path}",
                   "background.standardize=false", "n_images=4"])  # fmt: skip
    message = r"constant\.npy: the stored data are constant .*equals 0\.1\): zero variance"
    with pytest.raises(ConfigError, match=message):
        run(cfg, output_dir=tmp_path / "run")
    assert not (tmp_path / "run" / "results.h5").exists()


def test_a_volume_spoilt_after_the_scan_is_refused_when_read(tmp_path):
    good = np.random.default_rng(3).normal(size=(6, 2, 3, 3)).astype(np.float32)
    path = tmp_path / "data.h5"
    with h5py.File(path, "w") as handle:
        handle["volumes"] = good
    volumes = FileVolumes(path=path)
    with h5py.File(path, "r+") as handle:
        handle["volumes"][4, 0, 0, 0] = np.nan
    assert volumes.sample([0], stream=1).isfinite().all()
    with pytest.raises(ValueError, match=r"data\.h5: volume 4 \(file position\) holds NaN"):
        volumes.sample([1], stream=1)


# ==========================================================================================
# Run folders, sweeps, ranges, memory and several processes (torchstereo.engine, runner):
# each case gives the correct number or one clear line, before any work where it can.
# ==========================================================================================
TINY = ["size=8", "n_images=100", "batch_size=50", "progress=false", "tensorboard=false",
        "log_every=0"]  # fmt: skip


def _command(*overrides: str, cwd=None, new_session=False, **kwargs):
    env = dict(os.environ, PYTHONUNBUFFERED="1", HYDRA_FULL_ERROR="0")
    return subprocess.Popen(
        [sys.executable, "-m", "torchstereo", *overrides],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,
        **kwargs,
    )


def test_a_second_run_into_a_busy_folder_names_the_holder_and_leaves_the_first(tmp_path):
    folder = tmp_path / "run"
    slow = ["experiment=stereo_v_white", "size=16", "n_images=3000", "batch_size=50",
            "progress=false", "tensorboard=false", "log_every=0"]  # fmt: skip
    first = _command(*slow, "render.beta=30", f"hydra.run.dir={folder}")
    lock = folder / LOCK_NAME
    deadline = time.monotonic() + 60
    while not (lock.is_file() and lock.read_text().strip()) and first.poll() is None:
        assert time.monotonic() < deadline, "the first run never took its lock"
        time.sleep(0.05)
    holder = lock.read_text().strip()
    second = compose([*slow, "render.beta=10"])
    assert first.poll() is None, "the first run ended before the second one started"
    with pytest.raises(RunFolderBusyError, match=f"PID {holder}"):
        run(second, output_dir=folder)
    out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    stored = read_results(folder / "results.h5", datasets=False)
    assert "  beta: 30\n" in stored["attrs"]["config"]  # the first run's result, intact


def test_the_lock_is_exclusive_and_released():
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        with RunFolderLock(folder):
            with pytest.raises(RunFolderBusyError, match=f"PID {os.getpid()}"):
                RunFolderLock(folder).__enter__()
        with RunFolderLock(folder):  # released on exit
            pass


def test_a_bad_value_anywhere_in_a_sweep_stops_it_before_the_first_job(tmp_path):
    sweep = _command("-m", *TINY, "render.beta=0,nan,30", f"hydra.sweep.dir={tmp_path}")
    out, err = sweep.communicate(timeout=120)
    assert sweep.returncode == 2
    assert "sweep job #1" in err and "beta" in err and "Traceback" not in err
    assert not list(tmp_path.rglob("results.h5"))  # β = 0 did not run either


def test_a_sweep_folder_is_found_again_and_every_semantic_key_names_a_job(tmp_path):
    args = ("-m", *TINY, "batch_size=25,50")
    first = _command(*args, cwd=tmp_path)
    _, err = first.communicate(timeout=180)
    assert first.returncode == 0, err
    results = sorted(tmp_path.glob("outputs/multirun/*/*/results.h5"))
    assert len(results) == 2  # batch_size enters the fingerprint, so it names the folder
    assert results[0].parent.parent == results[1].parent.parent  # one folder for the sweep
    again = _command(*args, cwd=tmp_path)
    _, err = again.communicate(timeout=180)
    assert again.returncode == 0, err
    logs = "".join(p.read_text() for p in tmp_path.glob("outputs/multirun/*/*/*.log"))
    assert logs.count("already holds this finished run") == 2  # same folders, read back
    assert sorted(tmp_path.glob("outputs/multirun/*/*/results.h5")) == results


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["render.beta=400"], r"render.beta must be a stereo angle in degrees in \[-90, 90\]"),
        (["render.beta=360"], r"\[-90, 90\]"),
        (["render.beta=nan"], r"\[-90, 90\]"),
        (["batch_size=1000000"], "volume batch"),
        (["experiment=stereo_cho", "size=192"], "volume batch"),
        (
            ["render=absorption", "render.alpha=0.1", "estimator=theoretical", "background=lumpy"],
            "voxel covariance K_b",
        ),
        (["size=64", "render.beta=30", "n_images=8200"], "max_covariance_gb"),
    ],
)
def test_out_of_range_values_and_oversized_runs_fail_before_any_work(overrides, match):
    with pytest.raises(ConfigError, match=match):
        cfg = compose(overrides)
        check_memory_budget(RunSettings.from_config(cfg), build_points(cfg))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["batch_size=1000000"], "needs at least .*volume batch"),
        (["size=64", "render.beta=30", "n_images=8200"], "max_covariance_gb"),
        (["size=64", "render.beta=30", "n_images=8200", "max_memory_gb=0.5"], "needs at least"),
    ],
)
def test_a_run_its_sizes_refuse_is_refused_before_its_plans_are_built(
    overrides, match, monkeypatch
):
    from torchstereo.render import Renderer

    def no_plan(self):
        raise AssertionError("a plan was built for a run that its other buffers refuse")

    monkeypatch.setattr(Renderer, "build", no_plan)
    with pytest.raises(ConfigError, match=match):
        build_points(compose(overrides))  # the memory estimate is its last check


def test_the_plans_are_weighed_when_the_other_buffers_fit():
    from torchstereo.engine.memory import PLANS, memory_items, plan_bytes

    cfg = compose(["size=48", "render.beta=30"])
    points = build_points(cfg)
    without = memory_items(RunSettings.from_config(cfg), points, plans=False)
    assert set(memory_items(RunSettings.from_config(cfg), points)) - set(without) == {PLANS}
    rest, plans = sum(without.values()), plan_bytes(points)
    assert plans > 0
    cfg.max_memory_gb = (rest + plans / 2) / 1e9  # fits without the plans, not with them
    with pytest.raises(ConfigError, match="needs about"):
        check_memory_budget(RunSettings.from_config(cfg), points)
    cfg.max_memory_gb = (rest + 2 * plans) / 1e9
    check_memory_budget(RunSettings.from_config(cfg), points)


def test_a_finished_run_is_read_back_whatever_the_process_layout(tmp_path):
    cfg = compose(["experiment=stereo_v_white", *TINY])
    first = run(cfg, output_dir=tmp_path)
    layout = compose(["experiment=stereo_v_white", *TINY, "fabric=cpu_processes"])
    again = run(layout, output_dir=tmp_path)  # not "another configuration", and not rerun
    assert again["snr"] == first["snr"]
    assert not (tmp_path / "checkpoints").exists()  # removed after the finished run


def test_checkpoints_are_kept_on_request(tmp_path):
    run(compose(["experiment=stereo_v_white", *TINY, "keep_checkpoints=true"]),
        output_dir=tmp_path)  # fmt: skip
    assert (tmp_path / "checkpoints" / "rank0.pt").is_file()


def test_two_processes_log_the_snr_line_and_stop_cleanly_on_ctrl_c(tmp_path):
    folder = tmp_path / "run"
    args = ("experiment=stereo_v_white", "size=16", "n_images=20000", "batch_size=100",
            "checkpoint_every=1", "progress=false", "tensorboard=false", "log_every=0",
            "fabric=cpu_processes", "fabric.devices=2", f"hydra.run.dir={folder}")  # fmt: skip
    job = _command(*args, new_session=True)
    deadline = time.monotonic() + 120
    while not (folder / "checkpoints" / "rank1.pt").is_file() and job.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.1)
    os.killpg(job.pid, signal.SIGINT)
    _, err = job.communicate(timeout=120)
    assert job.returncode == 130, err
    assert "interrupted: checkpoints saved" in err and "Traceback" not in err
    short = [*args[:2], "n_images=300", *args[3:]]
    finished = _command(*short)  # a fresh folder of a short run: rank 0 logs the SNR line
    _, err = finished.communicate(timeout=180)
    assert finished.returncode == 0, err
    logs = [p.read_text() for p in folder.glob("*.log")]
    assert any("SNR = " in text for text in logs) and "SNR = " in err


def test_sigterm_from_a_scheduler_checkpoints_and_exits_143(tmp_path):
    """A batch scheduler stops a job with SIGTERM: the run saves whole steps, says so in one
    line with exit code 128 + 15, and the same command resumes from the checkpoint."""
    folder = tmp_path / "run"
    args = ("experiment=stereo_v_white", "size=16", "n_images=200000", "batch_size=100",
            "checkpoint_every=1", "progress=false", "tensorboard=false", "log_every=0",
            f"hydra.run.dir={folder}")  # fmt: skip
    job = _command(*args)
    deadline = time.monotonic() + 120
    while not (folder / "checkpoints" / "rank0.pt").is_file() and job.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.1)
    job.send_signal(signal.SIGTERM)
    _, err = job.communicate(timeout=120)
    assert job.returncode == 143, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err
    assert (folder / "checkpoints" / "rank0.pt").is_file()
    again = _command(*args[:2], "n_images=200000", *args[3:])
    time.sleep(0.5)
    deadline = time.monotonic() + 60
    log = folder / "torchstereo.log"
    while "resuming" not in (log.read_text() if log.exists() else "") and again.poll() is None:
        assert time.monotonic() < deadline, "the rerun did not resume"
        time.sleep(0.1)
    again.send_signal(signal.SIGINT)
    _, err = again.communicate(timeout=120)
    assert again.returncode == 130 and "resuming" in log.read_text(), err


@pytest.mark.parametrize("link", ["checkpoints", LOCK_NAME, "results.h5", "checkpoints/rank0.pt"])
def test_a_link_where_the_run_writes_is_refused_and_its_target_untouched(tmp_path, link):
    """A symbolic link in the run folder where the run writes or deletes (a linked
    checkpoints/ whose *.pt files would be removed, a lock file that would be truncated, …):
    one line, and the files outside are left as they were."""
    from torchstereo.engine.lock import RunFolderLinkError
    from torchstereo.io.checkpoint import remove_checkpoints

    outside = tmp_path / "precious"
    outside.mkdir()
    (outside / "keep.pt").write_bytes(b"precious")
    (outside / "precious.txt").write_text("precious")
    folder = tmp_path / "run"
    target = {"checkpoints": outside}.get(link, outside / "precious.txt")
    (folder / link).parent.mkdir(parents=True, exist_ok=True)
    (folder / link).symlink_to(target)
    with pytest.raises(RunFolderLinkError, match="is a symbolic link"):
        run(compose(["experiment=stereo_v_white", *TINY]), output_dir=folder)
    assert remove_checkpoints(folder) == [] or link != "checkpoints"
    assert (outside / "keep.pt").read_bytes() == b"precious"
    assert (outside / "precious.txt").read_text() == "precious"


@pytest.mark.parametrize(
    "values, key",
    [("roi=4,4.5", "roi"), ("signal.amplitude=0.07,1e308", "amplitude"),
     ("size=8,1000000", "size"), ("seed=0,18446744073709551616", "seed")],
)  # fmt: skip
def test_every_sweep_job_is_checked_whatever_its_check_raises(tmp_path, values, key):
    """Values that used to pass the sweep's pre-check (it caught only configuration errors)
    and fail in their own job after job #0 had run: one line, exit 2, nothing run."""
    sweep = _command("-m", *TINY, values, f"hydra.sweep.dir={tmp_path}")
    _, err = sweep.communicate(timeout=120)
    assert sweep.returncode == 2, err
    assert "sweep job #1" in err and key in err and "Traceback" not in err
    assert not list(tmp_path.rglob("results.h5"))


@pytest.mark.parametrize(
    "override, message",
    [("roi=nan", "roi must be"), ("roi=2.5", "roi must be"), ("roi=x", "roi must be"),
     ("signal.amplitude=1e308", "amplitude must be finite"), ("seed=18446744073709551616",
     r"seed must be an integer in \[0, 2\*\*64\)"), ("size=1000000", "one float32 volume")],
)  # fmt: skip
def test_command_line_mistakes_are_one_line_not_a_traceback(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message):
        run(compose(["experiment=stereo_v_white", *TINY, override]), output_dir=tmp_path)


def test_long_and_absolute_paths_name_one_short_portable_run_folder(tmp_path):
    """Two 95-character file names given as absolute paths: the run folder is one level below
    outputs/<observer>/ (no nesting from the paths' slashes), within the name limits, and says
    which files; before, the name crashed with 'File name too long'."""
    from torchstereo.config import NAME_MAX, run_folder_name

    rng = np.random.default_rng(0)
    names = {}
    for cls, shift in (("absent", 0.0), ("present", 0.5)):
        path = tmp_path / "data" / f"{cls}_{'x' * (95 - len(cls) - 5)}.npy"
        path.parent.mkdir(exist_ok=True)
        np.save(path, (rng.standard_normal((300, 4, 4)) + shift).astype(np.float32))
        names[cls] = path
    job = _command("experiment=user_images", f"images.absent={names['absent']}",
                   f"images.present={names['present']}", "progress=false", "tensorboard=false",
                   cwd=tmp_path)  # fmt: skip
    _, err = job.communicate(timeout=180)
    assert job.returncode == 0, err
    (folder,) = [p.parent for p in (tmp_path / "outputs").rglob("results.h5")]
    assert folder.parent == tmp_path / "outputs" / "User_Images"
    assert len(folder.name) <= NAME_MAX and "absent_xxx" in folder.name
    # the rule: a path gives its file name and a digest of itself; short keys are unchanged
    assert run_folder_name(["seed=1", "size=16"]) == "seed=1,size=16"
    other = run_folder_name([f"images.absent=/elsewhere/{names['absent'].name}"])
    assert other != run_folder_name([f"images.absent={names['absent']}"])

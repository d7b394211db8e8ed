"""What a results.h5 is trusted for: its checksum, its required keys, its declared sizes, and
the names of files written before the renaming (docs/design.md, Results file)."""

from __future__ import annotations

import logging
import tracemalloc

import h5py
import numpy as np
import pytest

from torchstereo.config import compose
from torchstereo.io.results import (
    MAX_DATASET_BYTES,
    MAX_UNBACKED_BYTES,
    ResultsError,
    read_results,
    write_results,
)
from torchstereo.report import load_runs, main
from torchstereo.runner import run

FAST = ["experiment=stereo_v_white", "size=8", "n_images=200", "batch_size=100",
        "progress=false", "tensorboard=false", "log_every=0"]  # fmt: skip


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run folder and its SNR, recomputed into a fresh copy by each test."""
    folder = tmp_path_factory.mktemp("finished")
    result = run(compose(FAST), output_dir=folder)
    return folder, result["snr"]


@pytest.fixture
def folder(finished, tmp_path):
    import shutil

    source, _ = finished
    target = tmp_path / "run"
    shutil.copytree(source, target)
    return target


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def _rerun(folder, caplog):
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="torchstereo"):
        return run(compose(FAST), output_dir=folder)


def test_an_edited_snr_is_recomputed_with_one_warning(finished, folder, caplog):
    _, snr = finished
    with h5py.File(folder / "results.h5", "r+") as handle:
        handle["snr"].attrs["snr"] = 42.0
    again = _rerun(folder, caplog)
    assert again["snr"] == pytest.approx(snr, rel=1e-12) and again["snr"] != 42.0
    (warning,) = _warnings(caplog)
    assert "checksum mismatch" in warning and str(folder / "results.h5") in warning
    assert "\n" not in warning
    assert not any("read back" in r.getMessage() for r in caplog.records)
    assert read_results(folder / "results.h5")["snr"]["snr"] == pytest.approx(snr, rel=1e-12)
    # the file written by the recomputation is trusted again: read back, not recomputed
    stamp = (folder / "results.h5").stat().st_mtime_ns
    assert _rerun(folder, caplog)["snr"] == again["snr"] and not _warnings(caplog)
    assert (folder / "results.h5").stat().st_mtime_ns == stamp


def test_one_flipped_bit_fails_the_checksum(folder):
    with h5py.File(folder / "results.h5", "r+") as handle:
        value = np.float64(handle["snr"].attrs["snr"])
        handle["snr"].attrs["snr"] = (value.view(np.uint64) ^ np.uint64(1)).view(np.float64)
    with pytest.raises(ResultsError, match="checksum mismatch"):
        read_results(folder / "results.h5", datasets=False)


def test_a_file_without_a_checksum_is_recomputed(finished, folder, caplog):
    _, snr = finished
    with h5py.File(folder / "results.h5", "r+") as handle:
        del handle.attrs["checksum"]
        handle["snr"].attrs["snr"] = 42.0
    again = _rerun(folder, caplog)
    assert again["snr"] == pytest.approx(snr, rel=1e-12)
    (warning,) = _warnings(caplog)
    assert "without a checksum" in warning and "recomputing" in warning


def test_an_edited_dataset_fails_its_digest_when_read(folder):
    with h5py.File(folder / "results.h5", "r+") as handle:
        handle["template"][0] += 1.0
    read_results(folder / "results.h5", datasets=False)  # the attributes are intact
    with pytest.raises(ResultsError, match="'template' does not match its digest"):
        read_results(folder / "results.h5")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda h: h["snr"].attrs.__delitem__("level"), "the /snr attribute 'level' is missing"),
        (lambda h: h.__delitem__("timing"), "the /timing group is missing"),
        (lambda h: h.__delitem__("snr"), "the /snr group is missing"),
    ],
)
def test_a_missing_key_is_one_line_in_the_runner_and_the_report(
    finished, folder, caplog, capsys, damage, message
):
    """A file written before checksums (no ``checksum``) that lacks what the read-back needs."""
    with h5py.File(folder / "results.h5", "r+") as handle:
        del handle.attrs["checksum"]
        damage(handle)
    path = folder / "results.h5"
    with pytest.raises(ResultsError, match=message):
        read_results(path, require={"snr": ("snr", "level")})
    assert load_runs(folder) == []
    err = capsys.readouterr().err.strip()
    assert err == f"skipping {path}: {message}"
    assert main([str(folder)]) == 2  # no usable run: refused in one line, no traceback
    assert "Traceback" not in capsys.readouterr().err
    _, snr = finished
    assert _rerun(folder, caplog)["snr"] == pytest.approx(snr, rel=1e-12)
    (warning,) = _warnings(caplog)
    assert warning == f"{path}: {message}; recomputing it"


def _plant(path, name: str, count: int, *, checksum: bool) -> None:
    """A dataset that declares ``count`` float64 values and stores none (a few hundred bytes:
    chunks never written read as their fill value)."""
    with h5py.File(path, "r+") as handle:
        if not checksum:
            del handle.attrs["checksum"]
        if name in handle:
            del handle[name]
        handle.create_dataset(name, shape=(count,), dtype="f8", chunks=(2**16,))


@pytest.mark.parametrize(
    ("count", "message"),
    [
        (MAX_DATASET_BYTES // 8 * 4, r"dataset 'kprime' declares shape \(\d+,\) of float64"),
        (MAX_UNBACKED_BYTES // 8 * 2, "more than the file stores"),
    ],
)
def test_a_planted_dataset_is_refused_before_it_is_read(folder, capsys, count, message):
    path = folder / "results.h5"
    before = path.stat().st_size
    _plant(path, "kprime", count, checksum=False)
    assert path.stat().st_size - before < 4096  # a few bytes declare gigabytes
    tracemalloc.start()
    try:
        with pytest.raises(ResultsError, match=message):
            read_results(path)
        assert load_runs(folder) == []
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 32 * 2**20  # nothing of the declared size was allocated
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"skipping {path}: ") and ("refused" in line or "stores" in line)


def test_a_dataset_planted_in_a_checksummed_file_fails_the_checksum(folder):
    _plant(folder / "results.h5", "planted", 2**20, checksum=True)
    with pytest.raises(ResultsError, match="checksum mismatch"):
        read_results(folder / "results.h5", datasets=False)


def test_the_report_reads_only_the_datasets_it_draws(folder, monkeypatch):
    """The covariance, the means and the template are never read by the report."""
    read = []
    original = h5py.Dataset.__getitem__

    def spy(self, key):
        read.append(self.name)
        return original(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    (loaded,) = load_runs(folder)
    assert "/covariance" not in read and "/template" not in read and "/mean_absent" not in read
    assert "/kprime" in read and "kprime" in loaded.data and "covariance" not in loaded.data


def test_files_written_before_the_renaming_are_read_with_the_new_names(tmp_path):
    path = tmp_path / "results.h5"
    write_results(
        path, root_attrs={}, snr={"snr": 1.0, "auc": 0.76, "auc_ci_low": 0.7, "auc_ci_high": 0.8},
        datasets={}, timing={"total_s": 1.0},
        groups={"decision": {"@auc": 0.74, "@ci_low": 0.7, "@ci_high": 0.78, "@snr": 0.9,
                             "@auc_from_snr": 0.74}},
    )  # fmt: skip
    with h5py.File(path, "r+") as handle:
        del handle.attrs["checksum"]
    stored = read_results(path)
    assert stored["snr"] == {"snr": 1.0, "auc_from_snr": 0.76, "auc_from_snr_ci_low": 0.7,
                             "auc_from_snr_ci_high": 0.8}  # fmt: skip
    assert stored["decision"] == {"auc": 0.74, "ci_low": 0.7, "ci_high": 0.78, "snr_test": 0.9,
                                  "auc_from_snr_test": 0.74}  # fmt: skip


def test_a_simulated_run_names_phi_of_snr_auc_from_snr(finished):
    """No test images: ``/snr`` holds ``auc_from_snr`` = Φ(SNR/√2), and no ``auc``."""
    from scipy.stats import norm

    source, _ = finished
    stored = read_results(source / "results.h5", datasets=False)
    snr = stored["snr"]
    assert "auc" not in snr and "decision" not in stored
    assert snr["auc_from_snr"] == pytest.approx(norm.cdf(snr["snr"] / np.sqrt(2)), rel=1e-12)
    assert snr["auc_from_snr_ci_low"] == pytest.approx(norm.cdf(snr["ci_low"] / np.sqrt(2)))
    assert snr["auc_from_snr_ci_high"] == pytest.approx(norm.cdf(snr["ci_high"] / np.sqrt(2)))

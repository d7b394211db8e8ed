"""The results file ``results.h5`` (schema: docs/design.md, Results file).

Layout::

    /                 attrs: config (resolved YAML), torchstereo_version, observer, seed,
                             fingerprint, complete, and provenance: git_commit, library versions,
                             device, host, date_utc, command_line
    /snr              attrs: snr, snr_biased, snr2_unbiased, ci_low, ci_high, level, auc,
                             auc_ci_low, auc_ci_high, gamma, rank, rank_structural, pinv,
                             pinv_threshold, snr_infinite, p, n_absent, n_present, estimator,
                             ci_method, ci_exact_low, ci_exact_high, se_ratio, skewness_absent,
                             skewness_present, kurtosis_absent, kurtosis_present,
                             interval_sample (docs/design.md, Statistics 9)
    /mean_absent, /mean_present, /signal (Δ), /template (K⁺Δ), /covariance (p ≤ 4096), /kprime
    /samples/absent, /samples/present     a few rendered images, (n, views, H, W)
    /timing           attrs: seconds per stage, images per second
    /convergence      optional: SNR and interval at increasing image counts
    /blocks           optional (paired_blocks): the estimate of each block of images alone
    /jackknife        optional (jackknife_blocks): the estimate without each block
    /influence        sampled runs: ψ/T of each image of the readout sample, per class (the
                      paired gain intervals; docs/design.md, Paired gain intervals)
    /slice_templates  optional (msCHO_a/b): the fitted slice templates
    /decision         optional (given images): attrs auc, ci_low, ci_high, se, interval, level,
                      n_absent, n_present, snr, auc_from_snr, split, test_fraction; datasets
                      t_absent, t_present (decision variables of the test images) and
                      positions_absent, positions_present (their positions in each class)

The file is built in memory, then written to a temporary name and renamed, so a reader never
sees a partial file; the root attribute ``complete`` is the last thing written. HDF5 never writes
to the disk itself: a full disk fails a plain write, reported as one
:class:`~torchstereo.io.DiskFullError` naming the file, with the previous file left intact.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from torchstereo.io._atomic import atomic_write

COVARIANCE_MAX_P = 4096


def _as_array(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def _attr(value: Any) -> Any:
    if value is None:
        return np.nan
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        return value.item()
    return value


def write_results(
    path: str | os.PathLike,
    *,
    root_attrs: Mapping[str, Any],
    snr: Mapping[str, Any],
    datasets: Mapping[str, Any],
    timing: Mapping[str, float],
    groups: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Write a complete results file atomically and return its path.

    ``datasets`` maps names (``"samples/absent"`` creates a group) to arrays or tensors;
    ``covariance`` is skipped when its side exceeds :data:`COVARIANCE_MAX_P`. ``groups`` adds extra
    groups of datasets (e.g. ``"convergence"``; a member named ``"@key"`` is the group's attribute
    ``key``). ``None`` attribute values are stored as NaN.
    Raises :class:`~torchstereo.io.DiskFullError` when the disk is full.
    """
    import h5py

    path = Path(path)
    image = io.BytesIO()
    # The whole file is built in memory (module docstring).
    with h5py.File(image, "w") as handle:
        for key, value in root_attrs.items():
            handle.attrs[key] = _attr(value)
        snr_group = handle.create_group("snr")
        for key, value in snr.items():
            snr_group.attrs[key] = _attr(value)
        for name, value in datasets.items():
            if value is None:
                continue
            array = _as_array(value)
            if name == "covariance" and array.shape[0] > COVARIANCE_MAX_P:
                continue
            # gzip saved 4.5% of a 2048² float64 covariance at 10× the write time (1.3 s):
            # large arrays of measured values are stored as they are
            compress = {"compression": "gzip", "compression_opts": 1}
            handle.create_dataset(name, data=array, **(compress if array.nbytes < 2**20 else {}))
        timing_group = handle.create_group("timing")
        for key, value in timing.items():
            timing_group.attrs[key] = float(value)
        for group_name, members in (groups or {}).items():
            group = handle.create_group(group_name)
            for name, value in members.items():
                if name.startswith("@"):  # an attribute of the group
                    group.attrs[name[1:]] = _attr(value)
                else:
                    group.create_dataset(name, data=_as_array(value))
        handle.attrs["complete"] = True
    atomic_write(path, image.getbuffer())
    return path


def read_results(path: str | os.PathLike, *, datasets: bool = True) -> dict[str, Any]:
    """Read a results file into plain Python: ``{"attrs", "snr", "timing", <dataset names>...}``.

    Raises ``ValueError`` if the file is not a complete torchstereo results file.
    """
    import h5py

    out: dict[str, Any] = {}
    with h5py.File(path, "r") as handle:
        if not handle.attrs.get("complete", False):
            raise ValueError(f"{path} is not a complete results file (no 'complete' attribute)")
        out["attrs"] = {key: _decode(value) for key, value in handle.attrs.items()}
        out["snr"] = {key: _decode(value) for key, value in handle["snr"].attrs.items()}
        out["timing"] = {key: float(value) for key, value in handle["timing"].attrs.items()}
        if "decision" in handle:
            out["decision"] = {k: _decode(v) for k, v in handle["decision"].attrs.items()}
        if datasets:

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset):
                    out[name] = obj[()]

            handle.visititems(visit)
    return out


def is_complete(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a complete results file (safe on missing or corrupt files)."""
    import h5py

    try:
        with h5py.File(path, "r") as handle:
            return bool(handle.attrs.get("complete", False))
    except (OSError, KeyError):
        return False


def _decode(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value

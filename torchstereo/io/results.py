"""The results file ``results.h5`` (schema: docs/design.md, Results file).

Layout::

    /                 attrs: config (resolved YAML), torchstereo_version, observer, seed,
                             fingerprint, checksum, complete, and provenance: git_commit,
                             library versions, device, host, date_utc, command_line
    /snr              attrs: snr, snr_biased, snr2_unbiased, ci_low, ci_high, level,
                             auc_from_snr, auc_from_snr_ci_low, auc_from_snr_ci_high, gamma,
                             rank, rank_structural, pinv, pinv_threshold, snr_infinite, p,
                             n_absent, n_present, estimator, ci_method, ci_exact_low,
                             ci_exact_high, se_ratio, skewness_absent, skewness_present,
                             kurtosis_absent, kurtosis_present, interval_sample
                             (docs/design.md, Statistics 9)
    /mean_absent, /mean_present, /signal (Δ), /template (K⁺Δ), /covariance (p ≤ 4096), /kprime
    /template_image   the template in image space (U w, or w), (views, H, W)
    /channel_matrix   with channels: U (views·H·W, p), the vectors being Uᵀ vec(L)
    /samples/absent, /samples/present     a few rendered images, (n, views, H, W)
    /timing           attrs: seconds per stage, images per second
    /convergence      optional: SNR and interval at increasing image counts
    /blocks           optional (paired_blocks): the estimate of each block of images alone
    /jackknife        optional (jackknife_blocks): the estimate without each block
    /influence        sampled runs: ψ/T of each image of the readout sample, per class (the
                      paired gain intervals; docs/design.md, Paired gain intervals)
    /slice_templates  optional (msCHO_a/b): the fitted slice templates
    /decision         optional (given images): attrs auc, ci_low, ci_high (the interval of
                      auc), se, interval, level, n_absent, n_present, snr_test,
                      auc_from_snr_test, split, test_fraction; datasets t_absent, t_present
                      (decision variables of the test images) and positions_absent,
                      positions_present (their positions in each class)

Names (one meaning each): ``auc`` is the empirical (Mann–Whitney) AUC of the test images and
exists only where there are test images (``/decision``); ``auc_from_snr`` is Φ(SNR/√2) of the
training estimate ``snr``; ``snr_test`` is the decision-variable SNR of the test images and
``auc_from_snr_test`` its Φ(snr_test/√2). Files written before these names (``/snr`` ``auc``,
``/decision`` ``snr``) are read with the old names mapped to the new (:data:`RENAMED`).

The file is built in memory, then written to a temporary name and renamed, so a reader never
sees a partial file; the root attribute ``complete`` is the last thing written. HDF5 never writes
to the disk itself: a full disk fails a plain write, reported as one
:class:`~torchstereo.io.DiskFullError` naming the file, with the previous file left intact.

Trust. Every dataset carries the attribute ``sha256``, the digest of its values, and the root
attribute ``checksum`` is the SHA-256 of a canonical serialisation of every object's name,
kind, shape, type and attributes (these digests among them; ``checksum`` and ``complete`` left
out). :func:`read_results` recomputes it from the attributes alone, and checks each dataset it
reads against its digest, so a file changed after it was written (an attribute set by hand, a
flipped bit, a planted dataset) raises :class:`ResultsError`. The digest is not keyed: it
detects damage and edits, not a forger who recomputes it. Before reading any dataset or
attribute its size is taken from the file's headers and an absurd one is refused in one line
(:data:`MAX_DATASET_BYTES`, :data:`MAX_UNBACKED_BYTES`, :data:`MAX_ATTRIBUTE_BYTES`).
"""

from __future__ import annotations

import hashlib
import io
import os
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from torchstereo.io._atomic import atomic_write

COVARIANCE_MAX_P = 4096

#: The largest dataset read: twice the largest covariance kept (p = 4096, float64: 128 MiB).
MAX_DATASET_BYTES = 2 * COVARIANCE_MAX_P**2 * 8
#: At most this many bytes of the datasets read may be declared without being stored in the
#: file (gzip, used only below 1 MiB per dataset, or fill values of chunks never written).
MAX_UNBACKED_BYTES = 64 * 2**20
#: The largest attribute read (the resolved YAML configuration is a few kB).
MAX_ATTRIBUTE_BYTES = 16 * 2**20

#: Attribute names of files written before the renaming, per group: old → new.
RENAMED = {
    "snr": {
        "auc": "auc_from_snr",
        "auc_ci_low": "auc_from_snr_ci_low",
        "auc_ci_high": "auc_from_snr_ci_high",
    },
    "decision": {"snr": "snr_test", "auc_from_snr": "auc_from_snr_test"},
}

#: The ``/decision`` attributes under the flat names of ``summary.csv``, TensorBoard and the
#: hparams, where the interval of ``auc`` needs its prefix: ``/decision`` name → flat name.
DECISION_FLAT = {
    "auc": "auc",
    "ci_low": "auc_ci_low",
    "ci_high": "auc_ci_high",
    "snr_test": "snr_test",
    "auc_from_snr_test": "auc_from_snr_test",
}

#: Root attributes that the checksum leaves out: the checksum itself, and the completion mark
#: written after it.
_UNSUMMED = ("checksum", "complete")


class ResultsError(ValueError):
    """A results file that cannot be used as it is: ``str()`` is one line naming the file and
    what is wrong (``reason``)."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason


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


def _field(hasher, data: bytes) -> None:
    """One length-prefixed field of the canonical serialisation (so fields never run together)."""
    hasher.update(len(data).to_bytes(8, "little"))
    hasher.update(data)


def _value_bytes(value: Any) -> bytes:
    """A value read from HDF5 as canonical bytes: text as UTF-8, numbers as little-endian
    values with their type and shape."""
    if isinstance(value, bytes):
        return b"b" + value
    if isinstance(value, str):
        return b"s" + value.encode()
    array = np.asarray(value)
    if array.dtype.kind in "OSU":
        items = [v.decode() if isinstance(v, bytes) else str(v) for v in array.ravel().tolist()]
        return b"t" + repr((array.shape, items)).encode()
    array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    return b"n" + repr((array.dtype.str, array.shape)).encode() + array.tobytes()


def _content_digest(array: np.ndarray) -> str:
    """The ``sha256`` of a dataset's values (type, shape, little-endian bytes), hashed from the
    array's own memory: no copy of a large covariance."""
    hasher = hashlib.sha256()
    array = np.asarray(array)
    if array.dtype.kind in "OSU" or array.dtype.fields is not None:
        _field(hasher, _value_bytes(array))
        return hasher.hexdigest()
    array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    _field(hasher, repr((array.dtype.str, array.shape)).encode())
    hasher.update(memoryview(array.reshape(-1)).cast("B"))
    return hasher.hexdigest()


def _objects(handle) -> list[tuple[str, Any]]:
    """Every group and dataset of the file, the root first, then by name."""
    found: list[tuple[str, Any]] = []
    handle.visititems(lambda name, obj: found.append((name, obj)))
    return [("", handle), *sorted(found, key=lambda item: item[0])]


def _checksum(handle, path: str | os.PathLike) -> str:
    """The SHA-256 of every object's name, kind, shape, type and attributes (module
    docstring), each attribute's size checked before it is read."""
    import h5py

    hasher = hashlib.sha256()
    for name, obj in _objects(handle):
        dataset = isinstance(obj, h5py.Dataset)
        _field(hasher, name.encode())
        _field(hasher, b"dataset" if dataset else b"group")
        if dataset:
            _field(hasher, repr((obj.shape, obj.dtype.str)).encode())
        for key in sorted(obj.attrs):
            if name == "" and key in _UNSUMMED:
                continue
            _field(hasher, key.encode())
            _field(hasher, _value_bytes(_read_attr(obj, key, name, path)))
    return hasher.hexdigest()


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
    ``key``). ``None`` attribute values are stored as NaN. Every dataset gets its ``sha256`` and
    the root its ``checksum`` (module docstring), just before ``complete``.
    Raises :class:`~torchstereo.io.DiskFullError` when the disk is full.
    """
    import h5py

    path = Path(path)
    image = io.BytesIO()

    def dataset(parent, name: str, array: np.ndarray, **options) -> None:
        created = parent.create_dataset(name, data=array, **options)
        created.attrs["sha256"] = _content_digest(np.asarray(array, dtype=created.dtype))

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
            dataset(handle, name, array, **(compress if array.nbytes < 2**20 else {}))
        timing_group = handle.create_group("timing")
        for key, value in timing.items():
            timing_group.attrs[key] = float(value)
        for group_name, members in (groups or {}).items():
            group = handle.create_group(group_name)
            for name, value in members.items():
                if name.startswith("@"):  # an attribute of the group
                    group.attrs[name[1:]] = _attr(value)
                else:
                    dataset(group, name, _as_array(value))
        handle.attrs["checksum"] = _checksum(handle, path)
        handle.attrs["complete"] = True
    atomic_write(path, image.getbuffer())
    return path


def read_results(
    path: str | os.PathLike,
    *,
    datasets: bool | Collection[str] = True,
    require: Mapping[str, Collection[str]] | None = None,
) -> dict[str, Any]:
    """Read a results file into plain Python: ``{"attrs", "snr", "timing", <dataset names>...}``
    (and ``"decision"``, the attributes of ``/decision``, where the run had test images).

    ``datasets``: ``True`` reads every dataset, ``False`` none, a collection of names reads
    those (a name ending in ``/`` every dataset under that group). ``require`` names the
    attributes the caller needs, per group (``""``: the root; ``{"snr": ("snr", "level")}``).
    The names of files written before the renaming are mapped to the new ones
    (:data:`RENAMED`).

    Raises :class:`ResultsError` (a ``ValueError``), one line naming the file, when the file is
    incomplete, lacks ``/snr``, ``/timing`` or a required attribute, fails its checksum or a
    dataset's digest, or declares a dataset or attribute too large to be one of ours; before
    reading any value that is too large.
    """
    import h5py

    out: dict[str, Any] = {}
    with h5py.File(path, "r") as handle:
        if not handle.attrs.get("complete", False):
            raise ResultsError(path, "not a complete results file (no 'complete' attribute)")
        for group in ("snr", "timing"):
            if not _has_group(handle, group):
                raise ResultsError(path, f"the /{group} group is missing")
        checksum = _read_attr(handle, "checksum", "", path) if "checksum" in handle.attrs else None
        if checksum is not None and _decode(checksum) != _checksum(handle, path):
            raise ResultsError(path, "checksum mismatch: the file was changed after it was written")
        out["attrs"] = _attrs(handle, "", path)
        out["snr"] = _renamed("snr", _attrs(handle["snr"], "snr", path))
        out["timing"] = {k: float(v) for k, v in _attrs(handle["timing"], "timing", path).items()}
        if _has_group(handle, "decision"):
            out["decision"] = _renamed("decision", _attrs(handle["decision"], "decision", path))
        for group, keys in (require or {}).items():
            found = out["attrs"] if group == "" else out.get(group)
            if found is None:
                raise ResultsError(path, f"the /{group} group is missing")
            missing = [key for key in keys if key not in found]
            if missing:
                where = "root" if group == "" else f"/{group}"
                names = ", ".join(repr(k) for k in missing)
                verb = "attribute {} is" if len(missing) == 1 else "attributes {} are"
                raise ResultsError(path, f"the {where} {verb.format(names)} missing")
        if datasets:
            wanted = None if datasets is True else tuple(datasets)
            found = [
                (name, obj)
                for name, obj in _objects(handle)[1:]
                if isinstance(obj, h5py.Dataset) and _wanted(name, wanted)
            ]
            unbacked = 0
            for name, obj in found:
                unbacked += _check_dataset(obj, name, path)
                if unbacked > MAX_UNBACKED_BYTES:
                    raise ResultsError(
                        path,
                        f"its datasets declare {unbacked:,} bytes more than the file stores "
                        f"(at most {MAX_UNBACKED_BYTES:,}): not a results file of torchstereo",
                    )
            for name, obj in found:
                value = obj[()]
                if checksum is not None:
                    digest = obj.attrs.get("sha256")
                    if digest is None or _decode(digest) != _content_digest(value):
                        raise ResultsError(
                            path, f"dataset {name!r} does not match its digest: the file was "
                            "changed after it was written"
                        )  # fmt: skip
                out[name] = value
    return out


def _has_group(handle, name: str) -> bool:
    """Whether ``name`` is a group of this file itself (a link to another file is not)."""
    import h5py

    link = handle.get(name, getlink=True)
    return isinstance(link, h5py.HardLink) and isinstance(handle[name], h5py.Group)


def _wanted(name: str, wanted: tuple[str, ...] | None) -> bool:
    if wanted is None:
        return True
    return any(name == w or (w.endswith("/") and name.startswith(w)) for w in wanted)


def _check_dataset(obj, name: str, path) -> int:
    """The declared size of a dataset checked from its header before it is read: refused above
    :data:`MAX_DATASET_BYTES`; returns the bytes it declares beyond what the file stores."""
    declared = int(np.prod(obj.shape, dtype=np.float64) * obj.dtype.itemsize)
    if declared > MAX_DATASET_BYTES:
        raise ResultsError(
            path,
            f"dataset {name!r} declares shape {obj.shape} of {obj.dtype} ({declared:,} bytes, "
            f"at most {MAX_DATASET_BYTES:,}): refused, not a results file of torchstereo",
        )
    return max(0, declared - int(obj.id.get_storage_size()))


def _read_attr(obj, key: str, where: str, path) -> Any:
    """One attribute, its declared size checked before it is read."""
    import h5py

    aid = h5py.h5a.open(obj.id, key.encode())
    declared = int(np.prod(aid.shape or (), dtype=np.float64) * aid.dtype.itemsize)
    if declared > MAX_ATTRIBUTE_BYTES:
        raise ResultsError(
            path,
            f"attribute {key!r} of /{where} declares {declared:,} bytes (at most "
            f"{MAX_ATTRIBUTE_BYTES:,}): refused, not a results file of torchstereo",
        )
    return obj.attrs[key]


def _attrs(obj, where: str, path) -> dict[str, Any]:
    return {key: _decode(_read_attr(obj, key, where, path)) for key in obj.attrs}


def _renamed(group: str, attrs: dict[str, Any]) -> dict[str, Any]:
    """The attributes of a file written before the renaming under their new names."""
    renamed = RENAMED[group]
    if not any(old in attrs for old in renamed) or any(new in attrs for new in renamed.values()):
        return attrs
    return {renamed.get(key, key): value for key, value in attrs.items()}


def flat_decision(decision: Mapping[str, Any]) -> dict[str, float]:
    """The ``/decision`` attributes that :data:`DECISION_FLAT` names, under their flat names."""
    return {flat: float(decision[key]) for key, flat in DECISION_FLAT.items() if key in decision}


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

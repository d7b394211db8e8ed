"""User volumes as a background: run the observers on your own data.

:class:`FileVolumes` reads stored volumes (NumPy, HDF5, or NIfTI when ``nibabel`` is
installed) and serves them through the background interface (``shape``, ``sample``,
``mean_value``, ``covariance``), so that they take the place of a simulated background b in
``g = b + s``: the signal-absent class is the stored volumes, the signal-present class the
stored volumes with the signal added by the run.

Supported layouts (volume axes ``(z, y, x) = (D, H, W)``; docs/design.md, Geometry conventions):

- ``.npy``: an array ``(N, D, H, W)`` (N volumes) or ``(D, H, W)`` (one volume); read
  memory-mapped;
- ``.npz``: the same, the array named by ``dataset`` (or the only array in the file);
- ``.h5`` / ``.hdf5`` / ``.hdf``: ``dataset`` names a dataset ``(N, D, H, W)`` or
  ``(D, H, W)``, or a group whose datasets are one volume ``(D, H, W)`` each (taken in name
  order); with ``dataset=None`` the file's only dataset, or the root group;
- ``.nii`` / ``.nii.gz`` (needs ``nibabel``): a 3D image ``(i, j, k)`` or a 4D series
  ``(i, j, k, t)``, read in stored voxel order with the scale factors applied; axes are mapped
  to ``(x, y, z)`` (no reorientation), volumes along t.

Independence of the classes (docs/design.md, Reproducibility). The signal-absent and
signal-present images must be independent; the same stored volume in both classes would pair
them. ``streams`` (default 2) splits the file into that many disjoint blocks of ``N // streams``
volumes: stream s, index i reads volume ``s·(N // streams) + i``. ``streams=1`` lets every
stream read the same volumes (paired classes, for estimators that allow it).

Moments are empirical: ``mean_value()`` is the mean over every voxel of every stored volume,
``mean(voxels)`` the per-voxel mean and ``covariance(voxels)`` the sample covariance
(denominator N − 1) of those voxels over the N stored volumes; ``has_analytic_covariance``
is False, so a run must not treat them as known exactly (use an empirical estimator).

Checks, before any work. The constructor reads the file once (whether or not it standardises):
it refuses complex or non-numeric data, NaN or Inf (naming the first such volume by its file
position) and constant data (zero variance over all stored volumes), each in one ``ValueError``
naming the file, and keeps the grand mean and standard deviation for ``standardize``. A volume
read later is checked again (the file may have changed). The same pass hashes the whole file
(SHA-256, :class:`InputFiles`): :attr:`FileVolumes.content_fingerprint` is that digest, so a
run's identity covers every byte of the data and not just their path, and
:meth:`FileVolumes.verify_unchanged` refuses, before a result or checkpoint is written, a file
edited since (docs/design.md, What a run trusts and what it refuses).

What a file may not do, each refused in one ``ValueError`` naming it: read other files (an HDF5
virtual dataset, external storage or external link), hide a pickle or a non-array member in an
``.npz``, or declare in its header more data than the memory can hold (an ``.npz`` member is
read whole; one item of any file is read and scanned in float64): sizes are taken from the
headers and weighed against the memory budget of a run
(:func:`torchstereo.resources.default_budget`) before anything is allocated.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import struct
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchstereo._validate import as_indices, as_size, as_uint64
from torchstereo.volumes.base import Background

_HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf")
_LAYOUTS = "(N, D, H, W) or (D, H, W)"


def refuse_dtypes(dtypes, where: str, what: str) -> None:
    """One ValueError for stored data an observer cannot read: complex or non-numeric."""
    for dtype in dtypes:
        if dtype.kind == "c":
            raise ValueError(
                f"{where}: the {what} are complex ({dtype}); an observer reads real values: "
                "store the magnitude or the real part"
            )
        if dtype.kind not in "biuf":
            raise ValueError(f"{where}: the {what} must hold numbers; got dtype {dtype}")


def refuse_non_finite(
    block: np.ndarray, positions: np.ndarray, dtypes, *, where: str, position: str, rule: str
) -> None:
    """One ValueError naming the first item of ``block`` (items along axis 0, at ``positions``)
    that holds NaN or ±Inf, ``"{where} {position number} {position}holds NaN; {rule}"``; a float64
    source is told that values beyond the float32 range read as Inf."""
    finite = np.isfinite(block).reshape(len(block), -1).all(axis=1)
    if finite.all():
        return
    first = int(np.flatnonzero(~finite)[0])
    item = block[first]
    what = " and ".join(
        name
        for name, found in (("NaN", np.isnan(item).any()), ("Inf", np.isinf(item).any()))
        if found
    )
    wide = any(d.kind == "f" and d.itemsize > 4 for d in dtypes)
    beyond = " (or values beyond the float32 range)" if "Inf" in what and wide else ""
    raise ValueError(f"{where} {int(positions[first])} {position}holds {what}{beyond}; {rule}")


#: Bytes of memory one stored value takes while an item is read and scanned: the stored value
#: (at most 8), its float32 copy, the float64 copy of the scan and its squared deviations.
SCAN_BYTES_PER_VALUE = 8 + 4 + 8 + 16


def refuse_oversized(where: str, what: str, nbytes: float) -> None:
    """One ValueError when reading ``what`` of ``where`` needs more than the memory budget of a
    run (:func:`torchstereo.resources.default_budget`); sizes come from headers, so this
    runs before anything is allocated."""
    from torchstereo.resources import default_budget

    budget = default_budget()
    if nbytes > budget:
        raise ValueError(
            f"{where}: {what} needs {nbytes / 1e9:.3g} GB of memory to read, more than the "
            f"{budget / 1e9:.3g} GB a run may use (80% of this machine's memory); crop or bin "
            "the data, or store fewer or smaller items"
        )


def refuse_item_size(where: str, item_shape: Sequence[int], what: str = "one item") -> None:
    """:func:`refuse_oversized` for one item of ``item_shape`` read and scanned."""
    values = math.prod(int(s) for s in item_shape)
    refuse_oversized(where, f"{what} {tuple(int(s) for s in item_shape)}",
                     values * SCAN_BYTES_PER_VALUE)  # fmt: skip


def regular_file(path: Path) -> bool:
    """``path`` is a regular file (a link to one counts): never a folder, FIFO or device, which
    opening could block on or read without end."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


# ------------------------------------------------------------------ whole-file digests
_READ_BYTES = 8 * 2**20
_digests: dict[tuple, str] = {}  # a file's os.stat identity → SHA-256 of the whole file


def _identity(info: os.stat_result) -> tuple:
    """What changes whenever a file is written: a rewrite changes ``st_ctime_ns`` even when the
    modification time is set back."""
    return (info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns, info.st_ctime_ns)


class _WholeHash:
    """SHA-256 of one file read front to back, in steps, in the format of
    :func:`torchstereo.io.files.file_fingerprint` for a file it hashes whole (so a file of at
    most its ``FULL_HASH_BYTES`` has the same fingerprint either way)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.handle = open(path, "rb")  # noqa: SIM115 - closed by finish()
            info = os.fstat(self.handle.fileno())
        except OSError as err:
            raise ValueError(f"{path}: cannot be read ({err.strerror or err})") from err
        self.identity, self.size, self.done = _identity(info), info.st_size, 0
        self.hash = hashlib.sha256(b"torchstereo-file\0full" + struct.pack("<Q", self.size))

    def read(self, nbytes: int) -> int:
        """Hash up to ``nbytes`` more bytes; returns how many were read (0 at the end)."""
        try:
            chunk = self.handle.read(max(0, min(nbytes, _READ_BYTES)))
        except OSError as err:
            self.handle.close()
            raise ValueError(f"{self.path}: cannot be read ({err.strerror or err})") from err
        self.hash.update(chunk)
        self.done += len(chunk)
        return len(chunk)

    def finish(self) -> tuple[tuple, str]:
        while self.read(_READ_BYTES):
            pass
        self.handle.close()
        return self.identity, self.hash.hexdigest()


class InputFiles:
    """The files a source reads, each hashed whole once and checked unchanged later.

    A pass over the data hashes the files in step with it (:meth:`begin`, :meth:`advance` with
    the fraction of the data read so far, :meth:`end`): the bytes are read while the pass
    reads them, so the digest costs no second pass over the disk. :meth:`digest` gives a file's
    digest (hashing it then if no pass did); :meth:`verify_unchanged` compares each file with
    the state it was hashed in: an unchanged ``os.stat`` (device, inode, size, modification and
    change times) is the same file, otherwise the file is hashed again and a different digest
    is refused in one :class:`~torchstereo.config.ConfigError`.
    """

    def __init__(self, paths: Iterable[Path]) -> None:
        self.paths = [Path(p) for p in paths]
        self.hashed: dict[Path, tuple[tuple, str]] = {}
        self._pass: list[_WholeHash | Path] | None = None
        self._total = 0

    def _known(self, path: Path) -> tuple[tuple, str] | None:
        try:
            identity = _identity(os.stat(path))
        except OSError:
            return None
        digest = _digests.get(identity)
        return None if digest is None else (identity, digest)

    def begin(self) -> None:
        """Start hashing, alongside a pass over the data, the files not hashed yet."""
        todo = []
        for path in self.paths:
            known = self.hashed.get(path) or self._known(path)
            if known is not None:
                self.hashed[path] = known
            else:
                todo.append(path)
        self._pass = todo
        self._total = sum(_size(p) for p in todo)
        self._read = 0

    def advance(self, fraction: float) -> None:
        """Hash the files of the pass up to ``fraction`` of their bytes."""
        if not self._pass:
            return
        target = fraction * self._total
        while self._pass and self._read < target:
            current = self._pass[0]
            if isinstance(current, Path):
                current = self._pass[0] = _WholeHash(current)
            got = current.read(int(math.ceil(target - self._read)))
            self._read += got
            if got == 0 or current.done >= current.size:
                self._store(current)
                self._pass.pop(0)

    def end(self) -> None:
        """Hash what the pass left."""
        while self._pass:
            current = self._pass.pop(0)
            self._store(current if isinstance(current, _WholeHash) else _WholeHash(current))
        self._pass = None

    def abort(self) -> None:
        """Drop a pass that stopped early (its files are hashed whole when next asked for)."""
        for current in self._pass or ():
            if isinstance(current, _WholeHash):
                current.handle.close()
        self._pass = None

    def _store(self, whole: _WholeHash) -> None:
        identity, digest = whole.finish()
        self.hashed[whole.path] = (identity, digest)
        _digests[identity] = digest

    def digest(self, path: Path) -> str:
        """SHA-256 (hex) of the whole file ``path``, as it was when first hashed."""
        path = Path(path)
        if path not in self.hashed:
            self.hashed[path] = self._known(path) or _WholeHash(path).finish()
            _digests[self.hashed[path][0]] = self.hashed[path][1]
        return self.hashed[path][1]

    def verify_unchanged(self) -> None:
        """Refuse (``ConfigError``, one line) a hashed file whose content changed since."""
        from torchstereo.errors import ConfigError

        for path, (identity, digest) in list(self.hashed.items()):
            try:
                info = os.stat(path)
                if not stat.S_ISREG(info.st_mode):  # never opened: a FIFO would block
                    raise OSError(0, "it is no longer a regular file")
                if _identity(info) == identity:
                    continue
                identity, fresh_digest = _WholeHash(path).finish()
            except (OSError, ValueError) as err:
                reason = err.strerror if isinstance(err, OSError) and err.strerror else err
                raise ConfigError(
                    f"{path} can no longer be read since the run began ({reason}); nothing "
                    "was written"
                ) from None
            if fresh_digest != digest:
                raise ConfigError(
                    f"{path} changed during the run: its content differs from the one the run "
                    "started with, so the result would mix both; nothing was written. Rerun "
                    "once the file is final"
                )
            self.hashed[path] = (identity, digest)  # touched, not changed
            _digests[identity] = digest


def _size(path: Path) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0


# ------------------------------------------------------------------ HDF5 and npz headers
def _refuse_foreign_hdf5(f, name: str, where: Path) -> None:
    """One ValueError when the HDF5 object ``name`` of the open file ``f`` (or a group on its
    path, or for a group any member) reads another file: an external link, a virtual dataset
    or external raw storage (each could read any file of the host, unfingerprinted)."""
    import h5py

    def refuse(what: str, kind: str) -> None:
        raise ValueError(
            f"{where}: {what} reads other files ({kind}); copy the data into the file (for "
            "example with h5py: f.create_dataset(name, data=dataset[()])) and give that file"
        )

    parts = [p for p in name.split("/") if p]
    for depth in range(1, len(parts) + 1):  # each group on the way, before it is followed
        path = "/" + "/".join(parts[:depth])
        link = f.get(path, getlink=True)
        if link is None:
            return  # not there: the caller says so
        if isinstance(link, h5py.ExternalLink):
            refuse(
                f"{path!r} is an external link to {link.filename}:{link.path} and", "external link"
            )
    node = f.get(name) if parts else f
    if node is None:
        return
    nodes = []
    if isinstance(node, h5py.Group):
        for key in node:
            link = node.get(key, getlink=True)
            if isinstance(link, h5py.ExternalLink):
                refuse(
                    f"member {key!r} of {node.name!r} is an external link to "
                    f"{link.filename}:{link.path} and",
                    "external link",
                )
            member = node.get(key)
            if isinstance(member, h5py.Dataset):
                nodes.append(member)
    else:
        nodes.append(node)
    for item in [node, *nodes]:
        if item.file.filename != f.filename:  # a soft link on to an external one
            refuse(f"{item.name!r} is reached through a link to {item.file.filename} and",
                   "external link")  # fmt: skip
    for dataset in nodes:
        if dataset.is_virtual:
            refuse(f"dataset {dataset.name!r} is a virtual dataset and", "virtual dataset")
        if dataset.external:
            files = ", ".join(sorted({str(e[0]) for e in dataset.external}))
            refuse(f"dataset {dataset.name!r} is stored in {files} and", "external storage")


def _npy_header(handle, version: tuple[int, int]):
    """``(shape, fortran_order, dtype)`` of the ``.npy`` header after its magic string."""
    from numpy.lib import format as npy

    if version == (1, 0):
        return npy.read_array_header_1_0(handle)
    if version == (2, 0):
        return npy.read_array_header_2_0(handle)
    try:  # version 3 (UTF-8 field names): the reader numpy itself uses
        from numpy.lib._format_impl import _read_array_header
    except ImportError:  # older numpy
        from numpy.lib.format import _read_array_header
    return _read_array_header(handle, version)


def _read_npz(path: Path, dataset: str | None, *, header_only: bool = False):
    """The array ``dataset`` (or the only one) of the ``.npz`` file ``path``, read once its
    header (shape and type, from the zip member) shows it is a plain array that fits the
    memory budget; with ``header_only``, its ``(shape, dtype)`` without reading it."""
    from numpy.lib import format as npy

    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        raise ValueError(f"{path}: not a readable .npz file ({err})") from None
    with archive:
        members = archive.namelist()
        arrays = [m[:-4] for m in members if m.endswith(".npy")]
        if dataset is None:
            if len(members) != 1:
                raise ValueError(
                    f"{path}: name the array with dataset= (arrays in the file: {arrays})"
                )
            member = members[0]
        elif f"{dataset}.npy" in members:
            member = f"{dataset}.npy"
        elif dataset in members:
            member = dataset
        else:
            raise ValueError(f"{path}: name the array with dataset= (arrays in the file: {arrays})")
        name = member[:-4] if member.endswith(".npy") else member
        info = archive.getinfo(member)
        try:
            with archive.open(member) as handle:
                version = npy.read_magic(handle)
                shape, _, dtype = _npy_header(handle, version)
        except (ValueError, EOFError, OSError, zipfile.BadZipFile) as err:
            raise ValueError(
                f"{path}: member {member!r} is not a NumPy array (.npy) ({err}); an .npz "
                "holds only arrays"
            ) from None
        if dtype.hasobject:
            raise ValueError(
                f"{path}: array {name!r} holds Python objects ({dtype}), which would need a "
                "pickle to read; store numbers"
            )
        nbytes = math.prod(shape) * dtype.itemsize
        refuse_oversized(str(path), f"array {name!r} {tuple(shape)} {dtype} (read whole, "
                         f"{info.compress_size / 1e6:.3g} MB compressed)", nbytes)  # fmt: skip
        if header_only:
            return tuple(int(n) for n in shape), np.dtype(dtype)
        try:
            with archive.open(member) as handle:
                array = npy.read_array(handle, allow_pickle=False)
        except (ValueError, EOFError, OSError, zipfile.BadZipFile) as err:
            raise ValueError(f"{path}: array {name!r} cannot be read ({err})") from None
    return array


def _suffix(path: Path) -> str:
    name = path.name.lower()
    return ".nii.gz" if name.endswith(".nii.gz") else path.suffix.lower()


class _Source:
    """Random access to items stored in one file: volumes ``[N, D, H, W]`` (``item_ndim=3``,
    the default) or any stack whose leading axis counts the items (``item_ndim=2``: images
    ``[N, H, W]``). A file holding ``item_ndim`` axes is a single item. ``item_ndim=None``: a
    stack whatever its items, ``[N, H, W]`` or ``[N, V, H, W]`` (the file is opened once)."""

    def __init__(self, path: Path, dataset: str | None, *, item_ndim: int | None = 3) -> None:
        self.path = path
        self.dataset = dataset
        self.item_ndim = None if item_ndim is None else int(item_ndim)
        suffix = _suffix(path)
        if suffix == ".npy":
            self.kind = "npy"
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
            self._array = arr
            self.raw_shape = tuple(arr.shape)
            self.dtypes = {arr.dtype}
        elif suffix == ".npz":
            self.kind = "npz"  # read whole on first use: the run's checks weigh it first
            shape, dtype = _read_npz(path, dataset, header_only=True)
            self._npz = (path, dataset)
            self.raw_shape = shape
            self.dtypes = {dtype}
        elif suffix in _HDF5_SUFFIXES:
            self.kind = "h5"
            self._init_hdf5()
        elif suffix in (".nii", ".nii.gz"):
            self.kind = "nifti"
            self._init_nifti()
        else:
            raise ValueError(
                f"{path}: unsupported file type {suffix!r}; expected .npy, .npz, "
                ".h5/.hdf5/.hdf, or .nii/.nii.gz"
            )
        if self.item_ndim is None:  # a stack: its items have one axis fewer than the file
            if len(self.raw_shape) not in (3, 4):
                raise ValueError(
                    f"{path}: images must be stored as (N, H, W) or (N, V, H, W); got shape "
                    f"{self.raw_shape}"
                )
            self.item_ndim = len(self.raw_shape) - 1
        layouts = _LAYOUTS if self.item_ndim == 3 else "(N, H, W)"
        ndims = (self.item_ndim, self.item_ndim + 1)
        what = "volumes" if self.item_ndim == 3 else "images"
        if len(self.raw_shape) not in ndims or min(self.raw_shape, default=0) < 1:
            raise ValueError(
                f"{path}: {what} must be stored as {layouts}; got shape {self.raw_shape}"
            )
        self.single = len(self.raw_shape) == self.item_ndim
        self.n = 1 if self.single else self.raw_shape[0]
        self.volume_shape = tuple(self.raw_shape[-self.item_ndim :])
        refuse_dtypes(self.dtypes, str(path), what)
        refuse_item_size(str(path), self.volume_shape, "one item")
        self.inputs = InputFiles([path])

    def _init_hdf5(self) -> None:
        import h5py

        with h5py.File(self.path, "r") as f:
            _refuse_foreign_hdf5(f, self.dataset or "/", self.path)
            node = f if self.dataset is None else f.get(self.dataset)
            if node is None:
                raise ValueError(f"{self.path}: no dataset or group {self.dataset!r} in the file")
            if isinstance(node, h5py.Group):
                members = sorted(node.keys())
                datasets = [k for k in members if isinstance(node[k], h5py.Dataset)]
                if self.dataset is None and len(datasets) == 1 and len(members) == 1:
                    self._h5_names = None
                    self._h5_path = node[datasets[0]].name
                    self.raw_shape = tuple(node[datasets[0]].shape)
                    self.dtypes = {node[datasets[0]].dtype}
                    return
                if not datasets or len(datasets) != len(members):
                    raise ValueError(
                        f"{self.path}: group {node.name!r} must hold only volume datasets "
                        f"(D, H, W); name one dataset with dataset= (members: {members})"
                    )
                shapes = {tuple(node[k].shape) for k in datasets}
                dims = (self.item_ndim,) if self.item_ndim is not None else (2, 3)
                if len(shapes) != 1 or len(next(iter(shapes))) not in dims:
                    raise ValueError(
                        f"{self.path}: the datasets of group {node.name!r} must all be volumes "
                        f"(D, H, W) of one shape; got shapes {sorted(shapes)}"
                    )
                self._h5_names = [node[k].name for k in datasets]
                self._h5_path = node.name
                self.raw_shape = (len(datasets), *next(iter(shapes)))
                self.dtypes = {node[k].dtype for k in datasets}
            else:
                self._h5_names = None
                self._h5_path = node.name
                self.raw_shape = tuple(node.shape)
                self.dtypes = {node.dtype}

    def _init_nifti(self) -> None:
        try:
            import nibabel
        except ImportError as err:
            raise ValueError(
                f"{self.path}: reading NIfTI needs the nibabel package (pip install nibabel)"
            ) from err
        img = nibabel.load(str(self.path))
        shape = tuple(int(s) for s in img.shape)
        if len(shape) in (3, 4):
            self.raw_shape = shape[::-1]  # (t, k, j, i): items along t, axes (z, y, x)
        else:
            raise ValueError(
                f"{self.path}: a NIfTI background must be 3D (i, j, k) or 4D (i, j, k, t); "
                f"got shape {shape}"
            )
        self._nifti = img
        self.dtypes = {np.dtype(img.get_data_dtype())}

    def read(self, file_indices: np.ndarray, dtype=np.float32) -> np.ndarray:
        """Volumes ``[b, D, H, W]`` as ``dtype`` (float32 unless asked) at the given file
        indices (any order, repeats ok)."""
        order = np.unique(file_indices)
        if self.kind in ("npy", "npz"):
            if self.kind == "npz" and getattr(self, "_array", None) is None:
                self._array = _read_npz(*self._npz)
            arr = self._array
            block = arr[None] if self.single else arr[order]
        elif self.kind == "h5":
            import h5py

            with h5py.File(self.path, "r") as f:
                if self._h5_names is not None:
                    block = np.stack([f[self._h5_names[i]][()] for i in order])
                elif self.single:
                    block = f[self._h5_path][()][None]
                else:
                    block = f[self._h5_path][order]
        else:
            proxy = self._nifti.dataobj
            if self.single:
                block = np.asarray(proxy, dtype=np.float64).T[None]
            else:
                block = np.stack(
                    [np.asarray(proxy[..., int(i)], dtype=np.float64).T for i in order]
                )
        with np.errstate(over="ignore"):  # beyond float32: Inf, refused by the finite check
            block = np.asarray(block, dtype=dtype)
        position = np.searchsorted(order, file_indices) if not self.single else file_indices * 0
        return block[position]


class FileVolumes(Background):
    """Background of stored volumes read from a user file (module docstring: layouts, moments).

    A finite source: :attr:`streams` disjoint blocks of :attr:`n_per_stream` volumes, read
    rather than drawn (:meth:`_fill`), behind the argument checks of
    :meth:`Background.sample`; ``white_variance`` is ``None`` (the data are not known iid).

    Args:
        path: the file (``.npy``, ``.npz``, ``.h5``/``.hdf5``/``.hdf``, ``.nii``/``.nii.gz``).
        dataset: the array (``.npz``), dataset or group (HDF5) holding the volumes.
        size: expected volume shape, an int (cube) or ``(D, H, W)``; ``None`` accepts the
            file's. A mismatch raises ``ValueError`` naming the file and both shapes.
        streams: number of disjoint blocks the file is split into (one per class; default 2,
            absent and present); stream s reads volumes ``s·(N // streams) …``.
        standardize: subtract the grand mean and divide by the grand standard deviation of the
            stored data, so that the data are in data units (mean 0, variance 1, as white
            noise N(0, 1)) and the paper's signal amplitudes keep their meaning.

    Example:
        >>> import tempfile, numpy as np, torch
        >>> from torchstereo.volumes.from_file import FileVolumes
        >>> f = tempfile.NamedTemporaryFile(suffix=".npy", delete=False).name
        >>> np.save(f, np.arange(4 * 2 * 3 * 3, dtype=np.float32).reshape(4, 2, 3, 3))
        >>> bg = FileVolumes(path=f, size=(2, 3, 3))
        >>> bg.shape, bg.n_per_stream
        ((2, 3, 3), 2)
        >>> bg.sample([1], seed=0, stream=1)[0, 0, 0, 0].item()  # file volume 2 + 1 = 3
        54.0
    """

    has_analytic_covariance = False

    def __init__(
        self,
        *,
        path: str | Path,
        dataset: str | None = None,
        size: int | Sequence[int] | None = None,
        streams: int = 2,
        standardize: bool = False,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"path {str(self.path)!r} is not a file")
        if isinstance(streams, bool) or int(streams) != streams or streams < 1:
            raise ValueError(f"streams must be a positive integer; got {streams!r}")
        self._source = _Source(self.path, dataset)
        super().__init__(self._source.volume_shape)
        found = self._source.volume_shape
        if size is not None:
            want = as_size(size)
            if want != found:
                raise ValueError(
                    f"{self.path}: volumes have shape (D, H, W) = {found} but size expects "
                    f"{want} (file layout {_LAYOUTS}, stored shape {self._source.raw_shape})"
                )
        self.streams = int(streams)
        self.n_volumes = self._source.n
        self.n_per_stream = self.n_volumes // self.streams
        if self.n_per_stream < 1:
            raise ValueError(
                f"{self.path}: holds {self.n_volumes} volume(s), too few for streams="
                f"{self.streams} (each stream needs at least one); use streams=1"
            )
        self.standardize = bool(standardize)
        self._shift, self._scale = 0.0, 1.0
        self._content_fingerprint: str | None = None
        self._grand = self._scan()
        if self.standardize:
            mean, std = self._grand
            self._shift, self._scale = mean, 1.0 / std

    def __len__(self) -> int:
        return self.n_per_stream

    def file_indices(self, indices: Tensor | Sequence[int] | range, stream: int = 0) -> np.ndarray:
        """File positions of class ``stream``'s volumes ``indices`` (checked)."""
        index, stream = as_indices(indices), as_uint64("stream", stream)
        self._check_request(index, stream)
        return self._positions(index, stream)

    def _check_request(self, index: Tensor, stream: int) -> None:
        """Stream ``s < streams`` and indices below ``n_per_stream`` (the file is finite)."""
        if stream >= self.streams:
            raise ValueError(
                f"stream must be < streams={self.streams} for {self.path} (file split into "
                f"{self.streams} disjoint blocks); got {stream}"
            )
        if index.numel() and int(index.max()) >= self.n_per_stream:
            raise ValueError(
                f"index {int(index.max())} is beyond {self.path}: it holds {self.n_volumes} "
                f"volume(s), {self.n_per_stream} per stream ({self.streams} streams), so "
                f"indices must lie in [0, {self.n_per_stream - 1}]"
            )

    def _positions(self, index: Tensor, stream: int) -> np.ndarray:
        """File positions ``s·n_per_stream + i`` of checked indices ``i`` of stream ``s``."""
        return index.numpy() + stream * self.n_per_stream

    def sample(
        self,
        indices: Tensor | Sequence[int] | range,
        seed: int = 0,
        *,
        stream: int = 0,
        device: torch.device | str | None = None,
        out: Tensor | None = None,
    ) -> Tensor:
        """Stored volumes ``Tensor[B, D, H, W]`` float32 of class ``stream``.

        As :meth:`Background.sample` (``out``: a buffer to write into and return); ``seed`` is
        accepted for the background interface and ignored (the data are fixed), so it may be
        left out.
        """
        return super().sample(indices, seed, stream=stream, device=device, out=out)

    def _fill(self, index: Tensor, seed: int, stream: int, out: Tensor) -> Tensor:
        """Read the stored volumes (``seed`` unused), standardized if asked, into ``out``."""
        positions = self._positions(index, stream)
        block = self._source.read(positions)
        self._check_finite(block, positions)  # the file may have changed since the scan
        volumes = torch.from_numpy(np.ascontiguousarray(block))
        if self.standardize:
            volumes = ((volumes.double() - self._shift) * self._scale).float()
        return out.copy_(volumes)

    @property
    def content_fingerprint(self) -> str:
        """SHA-256 (hex) of the whole file, taken by the scan's pass over it (in the format of
        :func:`torchstereo.io.files.file_fingerprint`'s full hash, whatever the file's size): a
        run's identity covers every byte, so other data under the same path, or an edit
        anywhere in the file, never count as the same run."""
        if self._content_fingerprint is None:
            self._content_fingerprint = self._source.inputs.digest(self.path)
        return self._content_fingerprint

    def verify_unchanged(self) -> None:
        """Refuse (``ConfigError``, one line naming the file) a file edited since its
        fingerprint was taken: called before a result or a checkpoint is written."""
        self.content_fingerprint  # noqa: B018 - taken now if it was not yet
        self._source.inputs.verify_unchanged()

    def _check_finite(self, block: np.ndarray, positions: np.ndarray) -> None:
        """Refuse volumes holding NaN or ±Inf, naming the first one's file position."""
        refuse_non_finite(
            block, positions, self._source.dtypes, where=f"{self.path}: volume",
            position="(file position) ", rule="a background must be finite",
        )  # fmt: skip

    #: Volumes are scanned in blocks of about this many bytes of float64.
    CHUNK_BYTES = 64 * 2**20

    def _chunks(self):
        """The stored volumes in file order, ``(positions, float32 [b, D, H, W])``, in blocks of
        about :attr:`CHUNK_BYTES` of float64."""
        chunk = max(1, self.CHUNK_BYTES // (8 * self.numel))
        for start in range(0, self.n_volumes, chunk):
            pos = np.arange(start, min(start + chunk, self.n_volumes))
            yield pos, self._source.read(pos)

    # (path, dataset) and the file's os.stat → (mean, std) of its stored data
    _scanned: dict[tuple, tuple[float, float]] = {}

    def _scan(self) -> tuple[float, float]:
        """One pass over the stored data, before any work: refuse NaN/Inf (naming the first bad
        volume) and constant data; return the grand mean and standard deviation (denominator
        count − 1) of the raw data, merged block by block in float64 (Chan et al.), so that
        standardising needs no second pass. Stored per file for an unchanged ``os.stat``."""
        stat = self.path.stat()
        key = (str(self.path.resolve()), self._source.dataset, stat.st_dev, stat.st_ino,
               stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns)  # fmt: skip
        cached = self._scanned.get(key)
        if cached is not None:
            return cached
        count, mean, m2 = 0, 0.0, 0.0
        low, high = math.inf, -math.inf
        inputs = self._source.inputs
        inputs.begin()  # the whole file hashed in step with the pass (content_fingerprint)
        try:
            for positions, block in self._chunks():
                inputs.advance((positions[-1] + 1) / self.n_volumes)
                self._check_finite(block, positions)
                low, high = min(low, float(block.min())), max(high, float(block.max()))
                x = block.astype(np.float64).ravel()
                n_b = x.size
                mean_b = float(x.mean())
                m2_b = float(np.square(x - mean_b).sum())
                total = count + n_b
                delta = mean_b - mean
                mean += delta * n_b / total
                m2 += m2_b + delta * delta * count * n_b / total
                count = total
        except BaseException:
            inputs.abort()
            raise
        inputs.end()
        if low == high:  # exact, where m2 may keep round-off
            raise ValueError(
                f"{self.path}: the stored data are constant (every voxel of the {self.n_volumes} "
                f"volume(s) equals {low:g}): zero variance, nothing for an observer to detect "
                "against"
            )
        moments = (mean, math.sqrt(m2 / max(count - 1, 1)))
        self._scanned[key] = moments
        return moments

    def _grand_moments(self) -> tuple[float, float]:
        """Grand mean and standard deviation of the raw stored data (from :meth:`_scan`)."""
        return self._grand

    def mean_value(self) -> float:
        """Empirical mean over every voxel of every stored volume (after ``standardize``)."""
        mean, _ = self._grand_moments()
        return (mean - self._shift) * self._scale

    def std_value(self) -> float:
        """Empirical standard deviation over every voxel of every stored volume (1 after
        ``standardize``)."""
        _, std = self._grand_moments()
        return std * self._scale

    def _voxels(self, voxels: Tensor | Sequence[int]) -> np.ndarray:
        v = torch.as_tensor(voxels)
        if v.numel() == 0:
            v = v.reshape(0).to(torch.int64)
        if v.ndim != 1 or v.is_floating_point() or v.dtype == torch.bool:
            raise ValueError("voxels must be a 1-D integer tensor of flat voxel indices")
        v = v.to("cpu", torch.int64).numpy()
        if v.size and (v.min() < 0 or v.max() >= self.numel):
            raise ValueError(f"voxels must lie in [0, {self.numel - 1}] for volumes {self.shape}")
        return v

    def mean(self, voxels: Tensor | Sequence[int]) -> Tensor:
        """Empirical mean ``float64 [n]`` of each voxel over the N stored volumes."""
        v = self._voxels(voxels)
        total = sum(c.reshape(len(c), -1)[:, v].astype(np.float64).sum(axis=0)
                    for _, c in self._chunks())  # fmt: skip
        return torch.from_numpy((total / self.n_volumes - self._shift) * self._scale)

    def covariance(self, voxels: Tensor | Sequence[int]) -> Tensor:
        """Sample covariance ``float64 [n, n]`` of the voxels with flat indices ``voxels``.

        Computed over the N stored volumes (all streams), denominator N − 1; flat indices in
        raveled ``(z, y, x)`` order. Needs N ≥ 2.
        """
        v = self._voxels(voxels)
        if self.n_volumes < 2:
            raise ValueError(
                f"{self.path} holds one volume: an empirical covariance needs at least two"
            )
        x = (
            np.concatenate(
                [c.reshape(len(c), -1)[:, v].astype(np.float64) for _, c in self._chunks()]
            )
            * self._scale
        )
        return torch.from_numpy(np.atleast_2d(np.cov(x, rowvar=False, ddof=1))).to(torch.float64)

    def _config(self) -> dict:
        return {
            "path": str(self.path),
            "dataset": self._source.dataset,
            "streams": self.streams,
            "standardize": self.standardize,
        }


def save_volumes(
    path: str | Path,
    background,
    n_volumes: int,
    *,
    seed: int = 0,
    stream: int = 0,
    batch_size: int = 64,
    dataset: str = "volumes",
) -> Path:
    """Write volumes ``0 … n_volumes − 1`` of ``background`` to an HDF5 file ``(N, D, H, W)``.

    The file reads back with ``FileVolumes(path=path, dataset=dataset)``: a stand-in for a
    user's own data set, or a fixed set of simulated volumes to share. Written to a temporary
    file beside ``path`` and renamed when complete (:func:`torchstereo.io._atomic.atomic_path`),
    so an interrupted write leaves no partial file under ``path``, and a full disk raises
    :class:`~torchstereo.io.DiskFullError`. Attributes record the background, seed and stream.
    """
    import h5py

    from torchstereo.io._atomic import atomic_path

    if isinstance(n_volumes, bool) or int(n_volumes) != n_volumes or n_volumes < 1:
        raise ValueError(f"n_volumes must be a positive integer; got {n_volumes!r}")
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer; got {batch_size!r}")
    path = Path(path)
    if path.suffix.lower() not in _HDF5_SUFFIXES:
        raise ValueError(f"path must end in one of {_HDF5_SUFFIXES}; got {str(path)!r}")
    shape = tuple(background.shape)
    with atomic_path(path) as partial, open(partial, "w+b") as raw:
        sink = _DeferredWriteErrors(raw)
        with h5py.File(sink, "w") as file:
            data = file.create_dataset(
                dataset, shape=(int(n_volumes), *shape), dtype="float32", chunks=(1, *shape)
            )
            data.attrs["background"] = type(background).__name__
            data.attrs["seed"] = int(seed)
            data.attrs["stream"] = int(stream)
            for start in range(0, int(n_volumes), int(batch_size)):
                if sink.error is not None:
                    break  # the disk is full: stop drawing volumes
                stop = min(int(n_volumes), start + int(batch_size))
                volumes = background.sample(range(start, stop), seed, stream=stream)
                data[start:stop] = volumes.numpy()
        sink.raise_first()
    return path


class _DeferredWriteErrors:
    """A binary file for HDF5 that keeps the first failed write (a full disk) to raise once
    HDF5 has closed the file: HDF5 left with a file it could not flush crashes the process at
    exit, where this way it closes cleanly and the caller gets the ``OSError``."""

    def __init__(self, raw) -> None:
        self.raw, self.error = raw, None

    def write(self, data) -> int:
        if self.error is None:
            try:
                return self.raw.write(data)
            except OSError as err:
                self.error = err
        return memoryview(data).nbytes

    def truncate(self, size=None) -> int:
        if self.error is None:
            try:
                return self.raw.truncate(size)
            except OSError as err:
                self.error = err
        return size if size is not None else self.raw.tell()

    def flush(self) -> None:
        if self.error is None:
            try:
                self.raw.flush()
            except OSError as err:
                self.error = err

    def __getattr__(self, name):  # seek, tell, read, readinto, ...
        return getattr(self.raw, name)

    def raise_first(self) -> None:
        self.flush()
        if self.error is not None:
            raise self.error

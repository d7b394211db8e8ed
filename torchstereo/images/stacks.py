"""Stacks of the user's images: one class of images, read lazily and checked once.

An :class:`ImageStack` is N items of one shape, addressed by position along the first axis:

- ``layout="images"``: 2D images ``(N, H, W)``;
- ``layout="views"``: multi-view sets ``(N, V, H, W)``, the views in display order (a stereo
  pair is ``V = 2``, left first, as the renderer writes them;
  docs/design.md, Geometry conventions);
- ``layout="volumes"``: volumes ``(N, D, H, W)``, axes ``(z, y, x)``.

A 3-D stack is images; a 4-D one must name its layout (views and volumes have the same shape,
and the channel designs and the region of interest treat them differently).

Sources: a NumPy array or a torch tensor (held as given), or a path:

- ``.npy`` (memory-mapped), ``.npz`` (``dataset`` names the array; read whole), HDF5
  ``.h5``/``.hdf5``/``.hdf`` (``dataset`` names a dataset, or a group of one dataset per
  item), NIfTI ``.nii``/``.nii.gz`` (``nibabel``; a 3-D file is a stack of images along k, a
  4-D one of volumes along t, axes reversed to ``(z, y, x)`` without reorientation);
- ``.tif``/``.tiff``: a multi-page TIFF, one page per image (``tifffile``);
- a folder, or a glob pattern, of PNG or TIFF files: one item per file, in name order
  (``imageio``; a multi-page TIFF file is one view set or volume).

Images are read as float32, the type of every rendered image; moments are accumulated in
float64. Nothing is loaded whole: :meth:`ImageStack.read` returns the items asked for, and
:meth:`ImageStack.scan` passes over the stack in blocks of about :attr:`CHUNK_BYTES`.
Checks before any work (each one ``ValueError`` line naming the source): complex or
non-numeric data (in every TIFF page and every file of a folder, not just the first), a
layout that does not match the shape, fewer than two items, NaN or Inf (the first bad item
named by its position) and a class whose items are all identical. From the headers, before
anything is decoded: TIFF pages of different shapes, an item too large for the memory budget
(:func:`torchstereo.volumes.from_file.refuse_oversized`), a PNG beyond Pillow's
decompression-bomb limit. A tensor in bfloat16 (or float8) is read as float32, which holds
each of its values exactly; a sparse tensor is made dense (when that fits the memory budget);
a meta tensor, which holds no values, is refused. A folder or pattern reads regular files
only: a folder, FIFO or device named ``*.png`` is skipped with one warning, never opened.

The files read are hashed whole during the scan (``torchstereo.volumes.from_file.InputFiles``):
:attr:`ImageStack.fingerprint` covers every byte, and :meth:`ImageStack.verify_unchanged`
refuses files edited since. An array given in memory is held as given; one that maps a file
(an ``np.memmap``, ``np.load(..., mmap_mode=...)``, any array whose ``.base`` chain reaches a
memory map, or on Linux any array or tensor whose bytes a mapped file holds, such as
``torch.from_numpy(memmap)``), whose file another process can edit during the run, has its
values hashed before the scan and again by :meth:`ImageStack.verify_unchanged`. A plain
in-memory array is not hashed: two SHA-256 passes over every image cost about as much as the
observer itself, and only the caller's own code can change it.
"""

from __future__ import annotations

import glob
import hashlib
import logging
import math
import mmap
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchstereo.volumes.base import tensor_view

__all__ = ["LAYOUTS", "ImageStack", "as_layout"]

#: The layouts of a stack and the number of axes of one item.
LAYOUTS = {"images": 2, "views": 3, "volumes": 3}
_IMAGE_SUFFIXES = (".png", ".tif", ".tiff")
_TIFF_SUFFIXES = (".tif", ".tiff")


def as_layout(layout: str | None, ndim: int, where: str) -> str:
    """The layout of a stack with ``ndim`` axes (``None``: from the shape where it is clear)."""
    if layout is not None and layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)} or null, got {layout!r}")
    if layout is None:
        if ndim == 3:
            return "images"
        if ndim == 4:
            raise ValueError(
                f"{where}: a 4-D stack (N, V, H, W) is either view sets (stereo pairs, left "
                'first) or volumes (N, D, H, W): say which, layout="views" or layout="volumes" '
                "in observe() (images.layout=views or volumes on the command line)"
            )
        raise ValueError(
            f"{where}: expected images (N, H, W), view sets (N, V, H, W) or volumes "
            f"(N, D, H, W); got {ndim} axes"
        )
    if LAYOUTS[layout] + 1 != ndim:
        shape = (
            "(N, H, W)"
            if layout == "images"
            else "(N, V, H, W)"
            if layout == "views"
            else ("(N, D, H, W)")
        )
        raise ValueError(
            f'{where}: layout="{layout}" (images.layout={layout} on the command line) needs a '
            f"stack {shape}; got {ndim} axes"
        )
    return layout


class _ArraySource:
    """An in-memory array or tensor: items along axis 0."""

    kind = "array"
    inputs = None  # no file to hash or check again

    def __init__(self, array) -> None:
        tensor = isinstance(array, torch.Tensor)
        if tensor:
            array = _tensor_values(array)
        self._array = np.asarray(array)
        self.raw_shape = tuple(self._array.shape)
        self.dtypes = {self._array.dtype}
        #: The memory map under the array (``np.memmap`` or ``mmap.mmap``, or the mapped
        #: region of a tensor's bytes), ``None`` for an array held in memory only. A NumPy
        #: array's ``.base`` chain names its map; a tensor's does not, so its bytes are looked
        #: up among the process's mapped regions (about a millisecond).
        self.mapping = _mapping(array)
        if self.mapping is None and tensor:
            self.mapping = _mapped_region(self._array)

    @property
    def mapped_file(self) -> str:
        """The file the array maps, as messages name it."""
        name = getattr(self.mapping, "filename", None)
        return str(name) if name else "a memory-mapped file"

    def mapping_readable(self) -> str | None:
        """Why the mapped file can no longer be read whole (a file cut shorter than the map,
        whose missing pages would kill the process when touched), or ``None``."""
        root = self.mapping
        try:
            if isinstance(root, np.memmap):
                if not root.filename:
                    return None
                size, needed = os.stat(root.filename).st_size, root.offset + root.nbytes
            elif isinstance(root, MappedRegion):
                size, needed = os.stat(root.filename).st_size, root.offset + root.nbytes
            else:
                size, needed = root.size(), len(root)
        except (OSError, ValueError):  # removed or renamed: the map keeps the old file's pages
            return None
        if size < needed:
            return f"the file holds {size} bytes, the map {needed}"
        return None

    def read(self, positions: np.ndarray, dtype=np.float32) -> np.ndarray:
        """The items at ``positions``; a run of consecutive positions is a view of the array
        where the type needs no conversion (no copy)."""
        consecutive = len(positions) > 0 and positions[-1] - positions[0] == len(positions) - 1
        if consecutive and len(positions) > 1:
            consecutive = bool((np.diff(positions) == 1).all())
        part = self._array[positions[0] : positions[-1] + 1] if consecutive else None
        with np.errstate(over="ignore"):
            return np.asarray(self._array[positions] if part is None else part, dtype=dtype)

    def fingerprint(self) -> str:
        digest = hashlib.sha256(str((self.raw_shape, self._array.dtype.str)).encode())
        flat = self._array.reshape(self.raw_shape[0], -1) if self.raw_shape else self._array
        step = max(1, (64 * 2**20) // max(1, flat[0].nbytes)) if flat.ndim else 1
        for start in range(0, len(flat), step):
            block = np.ascontiguousarray(flat[start : start + step])
            digest.update(block.reshape(-1).view(np.uint8))  # the bytes, without a copy
        return digest.hexdigest()


def _mapping(array) -> np.memmap | mmap.mmap | None:
    """The memory map an array's values live in: the innermost ``np.memmap`` or ``mmap.mmap``
    of its ``.base`` chain (views, ``np.asarray`` of a memmap, ``np.frombuffer`` of a map),
    ``None`` for memory that no map backs."""
    found = None
    seen = 0
    while array is not None and seen < 64:
        if isinstance(array, np.memmap):
            found = array
        if isinstance(array, mmap.mmap):
            found = array if found is None else found  # (a memmap names its file)
            break
        if isinstance(array, np.ndarray):
            array = array.base
        else:  # np.frombuffer's base is a memoryview of the exporter
            array = array.obj if isinstance(array, memoryview) else None
        seen += 1
    return found


@dataclass(frozen=True)
class MappedRegion:
    """A file mapped into this process that holds an array's bytes, found by their address:
    ``filename``, the file ``offset`` of the first byte, and ``nbytes``."""

    filename: str
    offset: int
    nbytes: int


def _mapped_region(array: np.ndarray, maps: str = "/proc/self/maps") -> MappedRegion | None:
    """The file whose map holds the bytes of ``array``, where the ``.base`` chain does not say
    (a torch tensor over an ``np.memmap``, ``torch.from_numpy(np.load(..., mmap_mode="r"))``):
    the region of this process's address space (Linux ``/proc/self/maps``) that contains the
    array's first byte, if a regular file backs it; ``None`` for anonymous memory, a deleted
    file, or where the platform has no such table."""
    if array.size == 0:
        return None
    start = int(array.__array_interface__["data"][0])
    try:
        with open(maps, encoding="ascii", errors="replace") as table:
            for line in table:
                fields = line.split(maxsplit=5)
                low, high = (int(bound, 16) for bound in fields[0].split("-"))
                if not low <= start < high:
                    continue
                path = fields[5].strip() if len(fields) == 6 else ""
                if not path.startswith("/") or path.endswith("(deleted)"):
                    return None
                if not os.path.isfile(path):
                    return None
                return MappedRegion(path, int(fields[2], 16) + start - low, int(array.nbytes))
    except (OSError, ValueError, IndexError):
        return None
    return None


def _tensor_values(tensor: torch.Tensor) -> np.ndarray:
    """The values of a torch tensor as a NumPy array: a meta tensor refused (it holds none), a
    sparse one made dense, bfloat16 and float8 as float32 (each value exactly), complex refused.
    """
    from torchstereo.volumes.from_file import refuse_oversized

    if tensor.is_complex():
        raise ValueError(
            f"images are complex ({tensor.dtype}): store the magnitude or the real part"
        )
    if tensor.device.type == "meta":
        raise ValueError(
            f"images are a meta tensor {tuple(tensor.shape)}: it holds no values; give the "
            "tensor with its data"
        )
    tensor = tensor.detach()
    if tensor.layout != torch.strided:  # sparse COO, CSR, CSC, BSR or BSC
        dense = f"the dense {tuple(tensor.shape)} {tensor.dtype} stack"
        refuse_oversized(f"images ({tensor.layout})", dense, tensor.numel() * tensor.element_size())
        tensor = tensor.to_dense()
    tensor = tensor.cpu()
    if tensor.is_floating_point() and tensor.dtype not in (torch.float16, torch.float32,
                                                           torch.float64):  # fmt: skip
        tensor = tensor.to(torch.float32)  # bfloat16, float8: fewer bits, each value exact
    try:
        return tensor.numpy()
    except TypeError as err:
        raise ValueError(f"images of type {tensor.dtype} cannot be read ({err})") from None


class _FileSource:
    """A NumPy, HDF5 or NIfTI file (the volume reader of :mod:`torchstereo.volumes.from_file`
    with the items' number of axes)."""

    kind = "file"

    def __init__(self, path: Path, dataset: str | None, item_ndim: int | None) -> None:
        from torchstereo.volumes.from_file import _Source

        self.path = path
        self._source = _Source(path, dataset, item_ndim=item_ndim)
        self.raw_shape = (self._source.n, *self._source.volume_shape)
        self.dtypes = self._source.dtypes
        self.inputs = self._source.inputs

    def read(self, positions: np.ndarray, dtype=np.float32) -> np.ndarray:
        return self._source.read(positions, dtype=dtype)

    def fingerprint(self) -> str:
        return self.inputs.digest(self.path)


class _TiffSource:
    """A multi-page TIFF file: one page per image, read page by page."""

    kind = "tiff"

    def __init__(self, path: Path) -> None:
        from torchstereo.volumes.from_file import InputFiles

        self.path = path
        shape, dtypes, count = _tiff_pages(path)
        self.raw_shape = (count, *shape)
        self.dtypes = dtypes
        self.inputs = InputFiles([path])

    def read(self, positions: np.ndarray) -> np.ndarray:
        tifffile = _optional("tifffile", self.path)
        order = np.unique(positions)
        with tifffile.TiffFile(self.path) as tif:  # page by page: each checked as it is read
            pages = [_page_values(tif.pages[int(i)], self.path, int(i)) for i in order]
        block = np.stack(pages).reshape(len(order), *self.raw_shape[1:])
        with np.errstate(over="ignore"):
            block = block.astype(np.float32)
        return block[np.searchsorted(order, positions)]

    def fingerprint(self) -> str:
        return self.inputs.digest(self.path)


def _tiff_pages(path: Path) -> tuple[tuple[int, ...], set, int]:
    """``(page shape, page types, page count)`` of a TIFF file from its page headers, nothing
    decoded; one ValueError for pages of different shapes, a complex or non-numeric page, or a
    page too large for the memory budget (the first such page named)."""
    from torchstereo.volumes.from_file import refuse_dtypes, refuse_item_size

    tifffile = _optional("tifffile", path)
    with tifffile.TiffFile(path) as tif:
        pages = list(tif.pages)
        if not pages:
            raise ValueError(f"{path}: the TIFF file holds no page")
        shape = tuple(int(s) for s in pages[0].shape)
        dtypes = set()
        for number, page in enumerate(pages):
            if tuple(int(s) for s in page.shape) != shape:
                raise ValueError(
                    f"{path}: page {number} has shape {tuple(page.shape)}, page 0 {shape}: "
                    "every page must have one shape"
                )
            dtype = np.dtype(page.dtype) if page.dtype is not None else np.dtype(object)
            refuse_dtypes([dtype], f"{path}: page {number}", "images")
            dtypes.add(dtype)
    refuse_item_size(str(path), shape, "one page")
    return shape, dtypes, len(pages)


def _page_values(page, path: Path, number: int) -> np.ndarray:
    """The decoded values of one TIFF page, refused when complex (the file may have changed
    since its header was read)."""
    from torchstereo.volumes.from_file import refuse_dtypes

    values = np.asarray(page.asarray())
    refuse_dtypes([values.dtype], f"{path}: page {number}", "images")
    return values


class _FolderSource:
    """PNG or TIFF files, one item each, in name order."""

    kind = "folder"

    def __init__(self, files: list[Path], where: str) -> None:
        from torchstereo.volumes.from_file import InputFiles

        self.files = files
        self.path = Path(where)
        self.inputs = InputFiles(files)
        first = self._load(files[0])
        self.raw_shape = (len(files), *first.shape)
        self.dtypes = {first.dtype}

    def _load(self, file: Path) -> np.ndarray:
        """One file's image, its size weighed from its header before it is decoded and its
        type checked (every file, not only the first)."""
        from torchstereo.volumes.from_file import refuse_dtypes, refuse_item_size

        if file.suffix.lower() in _TIFF_SUFFIXES:
            shape, _, count = _tiff_pages(file)
            tifffile = _optional("tifffile", file)
            with tifffile.TiffFile(file) as tif:
                pages = [_page_values(tif.pages[i], file, i) for i in range(count)]
            image = pages[0] if count == 1 else np.stack(pages)
        else:
            _png_header(file)
            image = np.asarray(_optional("imageio", file).v3.imread(file))
            refuse_item_size(str(file), image.shape, "the image")
        refuse_dtypes([image.dtype], str(file), "images")
        if image.ndim == 3 and image.shape[-1] in (3, 4) and file.suffix.lower() == ".png":
            raise ValueError(
                f"{file}: a colour image ({image.shape[-1]} channels); an observer reads "
                "grey levels: convert the images to greyscale first"
            )
        return image

    def read(self, positions: np.ndarray) -> np.ndarray:
        items = []
        for position in positions:
            image = self._load(self.files[int(position)])
            if image.shape != self.raw_shape[1:]:
                raise ValueError(
                    f"{self.files[int(position)]}: shape {image.shape}, but the first file of "
                    f"{self.path} has {self.raw_shape[1:]}: every image must have one shape"
                )
            items.append(image)
        with np.errstate(over="ignore"):
            return np.stack(items).astype(np.float32)

    def fingerprint(self) -> str:
        digest = hashlib.sha256()
        for file in self.files:
            digest.update(f"{file.name}:{self.inputs.digest(file)};".encode())
        return digest.hexdigest()


def _sum(block: np.ndarray) -> float:
    """The sum of ``block``'s values, accumulated in the block's float32: non-finite when some
    value is NaN or Inf (or, rarely, when the sum overflows, which the caller's exact check
    then clears), one vectorised pass without a float64 copy."""
    flat = block.reshape(-1)
    if flat.dtype == np.float32 and flat.flags.c_contiguous:  # torch's vectorised reduction
        return float(tensor_view(flat).sum())
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.add.reduce(flat, dtype=flat.dtype))


def _png_header(file: Path) -> None:
    """Weigh a PNG from its header (Pillow reads only the header on open): one ValueError
    beyond the memory budget or beyond Pillow's decompression-bomb limit, before decoding."""
    from torchstereo.volumes.from_file import refuse_item_size

    try:
        from PIL import Image
    except ImportError:  # imageio reads it some other way: weighed after decoding
        return
    try:
        with Image.open(file) as image:
            width, height = image.size
            bands = len(image.getbands())
    except Image.DecompressionBombError as err:
        raise ValueError(
            f"{file}: Pillow refuses it as a possible decompression bomb ({err}); if the image "
            "is genuine, raise PIL.Image.MAX_IMAGE_PIXELS before reading it"
        ) from None
    except OSError as err:
        raise ValueError(f"{file}: not a readable PNG image ({err})") from None
    refuse_item_size(str(file), (height, width) + ((bands,) if bands > 1 else ()), "the image")


def _optional(module: str, path) -> object:
    try:
        return __import__(module)
    except ImportError as err:
        raise ValueError(
            f"{path}: reading PNG/TIFF images needs the {module} package "
            "(pip install 'torchstereo[images]')"
        ) from err


def _open(source, dataset: str | None, layout: str | None, where: str):
    """The reader of ``source`` (array, tensor, file, TIFF, folder or glob)."""
    if isinstance(source, np.ndarray | torch.Tensor):
        return _ArraySource(source)
    if not isinstance(source, str | os.PathLike):
        raise ValueError(
            f"{where} must be a NumPy array, a torch tensor or a path, got {type(source).__name__}"
        )
    path = Path(source)
    # a path that exists is that path, whatever characters it holds ("scan[1]/absent" is not
    # the pattern that matches "scan1/absent"); only a path that does not exist is a pattern
    pattern = None
    if path.is_dir():
        pattern = os.path.join(glob.escape(str(path)), "*")
    elif not path.exists() and glob.has_magic(str(source)):
        pattern = str(source)
    if pattern is not None:
        from torchstereo.volumes.from_file import regular_file

        named = sorted(
            Path(f) for f in glob.glob(pattern) if Path(f).suffix.lower() in _IMAGE_SUFFIXES
        )
        files = [f for f in named if regular_file(f)]
        if len(files) < len(named):
            others = [f.name for f in named if not regular_file(f)]
            logging.getLogger("torchstereo").warning(
                "%s: skipping %d entr%s that %s not a regular file (a folder, FIFO or device "
                "is never opened as an image): %s",
                where, len(others), "y" if len(others) == 1 else "ies",
                "is" if len(others) == 1 else "are", ", ".join(others[:5]),
            )  # fmt: skip
        if not files:
            raise ValueError(f"{where}: no PNG or TIFF files in {source}")
        if not path.is_dir():
            logging.getLogger("torchstereo").info(
                "%s: the pattern %r matches %d PNG/TIFF files (%s … %s)",
                where, str(source), len(files), files[0], files[-1],
            )  # fmt: skip
        return _FolderSource(files, str(source))
    if not path.is_file():  # (a FIFO or a device is not a file: never opened)
        raise ValueError(f"{where}: {str(path)!r} is not a file, a folder or a glob pattern")
    if path.suffix.lower() in _TIFF_SUFFIXES:
        return _TiffSource(path)
    if path.suffix.lower() == ".png":
        raise ValueError(f"{path}: one PNG is one image; give the folder of a class's images")
    return _FileSource(path, dataset, LAYOUTS[layout] if layout is not None else None)


class ImageStack:
    """One class of the user's images (module docstring: sources, layouts, checks).

    Args:
        source: array, tensor, file, folder or glob pattern.
        layout: ``"images"``, ``"views"``, ``"volumes"`` or ``None`` (from the shape).
        dataset: the array (``.npz``) or dataset/group (HDF5) holding the images.
        name: what to call the stack in messages (``"absent"``, ``"present"``).

    Attributes:
        n: number of items; item_shape: ``(H, W)``, ``(V, H, W)`` or ``(D, H, W)``;
        shape3: the item as ``(views or slices, H, W)``, the shape the observer sees.

    Example:
        >>> import numpy as np
        >>> stack = ImageStack(np.random.default_rng(0).normal(size=(5, 8, 8)), name="absent")
        >>> stack.n, stack.layout, stack.shape3
        (5, 'images', (1, 8, 8))
    """

    #: The scan reads blocks of about this many bytes of float32.
    CHUNK_BYTES = 64 * 2**20

    def __init__(
        self, source, *, layout: str | None = None, dataset: str | None = None, name: str = ""
    ) -> None:
        self.name = name or "images"
        self.where = (
            f"{self.name} images" if not isinstance(source, str | os.PathLike) else str(source)
        )
        try:
            self._reader = _open(source, dataset, layout, self.where)
        except ValueError as error:
            if self.where in str(error):
                raise
            raise ValueError(f"{self.where}: cannot be read ({error})") from None
        except (OSError, KeyError, EOFError) as error:
            raise ValueError(f"{self.where}: cannot be read ({error})") from None
        if self._reader.kind != "file":  # (the file reader refuses them itself)
            from torchstereo.volumes.from_file import refuse_dtypes

            refuse_dtypes(self._reader.dtypes, self.where, "images")
        shape = tuple(int(s) for s in self._reader.raw_shape)
        self.layout = as_layout(layout, len(shape), self.where)
        self.n = shape[0]
        self.item_shape = shape[1:]
        if min(shape) < 1:
            raise ValueError(f"{self.where}: empty stack of shape {shape}")
        if self.n < 2:
            raise ValueError(
                f"{self.where}: holds {self.n} image; a class needs at least 2 (its covariance "
                "is estimated from them)"
            )
        self.shape3 = (1, *self.item_shape) if self.layout == "images" else self.item_shape
        self._fingerprint: str | None = None
        self._grand: float | None = None
        self._scanned = False

    @property
    def numel(self) -> int:
        return math.prod(self.item_shape)

    @property
    def dtypes(self) -> set:
        """The stored element types (one per file or dataset read)."""
        return set(self._reader.dtypes)

    def read(self, positions: Sequence[int] | np.ndarray, dtype=np.float32) -> np.ndarray:
        """Items at ``positions`` as ``dtype`` (float32, or float64 for arrays and NumPy, HDF5
        or NIfTI files that hold more) ``(b, *shape3)``, checked finite."""
        positions = np.asarray(positions, dtype=np.int64)
        if self._reader.kind in ("array", "file"):
            block = self._reader.read(positions, dtype=dtype)
        else:
            block = np.asarray(self._reader.read(positions), dtype=dtype)
        block = block.reshape(len(positions), *self.shape3)
        if not (self._scanned and self._reader.kind == "array"):  # (scanned arrays are finite)
            self._check_finite(block, positions)
        return block

    def _check_finite(self, block: np.ndarray, positions: np.ndarray) -> None:
        from torchstereo.volumes.from_file import refuse_non_finite

        refuse_non_finite(
            block, positions, self._reader.dtypes, where=f"{self.where}: image", position="",
            rule="images must be finite",
        )  # fmt: skip

    def chunks(self):
        """``(positions, block)`` over the whole stack in order, blocks of ~CHUNK_BYTES."""
        step = max(1, self.CHUNK_BYTES // (4 * self.numel))
        for start in range(0, self.n, step):
            positions = np.arange(start, min(start + step, self.n))
            yield positions, self.read(positions)

    def scan(self) -> float:
        """One pass before any work: refuse NaN/Inf (first bad image named) and a stack whose
        images are all identical; return the grand mean (summed block by block in float32,
        to about log2(n)·ε₃₂ of the mean absolute value)."""
        if self._grand is not None:
            return self._grand
        total = 0.0
        first: np.ndarray | None = None
        varies = False
        inputs = self._reader.inputs
        if getattr(self._reader, "mapping", None) is not None:
            self.fingerprint  # noqa: B018 - a mapped file's values, before any is used
        if inputs is not None:
            inputs.begin()  # the files hashed whole in step with the pass (fingerprint)
        try:
            for positions, block in self._raw_chunks():
                if inputs is not None:
                    inputs.advance((positions[-1] + 1) / self.n)
                if first is None:
                    first = block[0].copy()
                block_sum = _sum(block)  # a NaN or Inf makes it non-finite: only then is each
                if not math.isfinite(block_sum):  # image looked at
                    self._check_finite(block, positions)
                    block_sum = float(block.sum(dtype=np.float64))  # (a float32 overflow)
                total += block_sum
                varies = varies or bool((block[-1] != first).any()) or bool((block != first).any())
        except BaseException:
            if inputs is not None:
                inputs.abort()
            raise
        if inputs is not None:
            inputs.end()
        if not varies:
            raise ValueError(
                f"{self.where}: all {self.n} images are identical: their covariance is zero, "
                "so nothing can be estimated from them"
            )
        self._grand = total / (self.n * self.numel)
        self._scanned = True
        return self._grand

    def _raw_chunks(self):
        """``(positions, block)`` over the whole stack in order, without the finite check."""
        step = max(1, self.CHUNK_BYTES // (4 * self.numel))
        for start in range(0, self.n, step):
            positions = np.arange(start, min(start + step, self.n))
            block = self._reader.read(positions).reshape(len(positions), *self.shape3)
            yield positions, block

    @property
    def fingerprint(self) -> str:
        """SHA-256 of the stack's content (the whole files' bytes, or the array's values)."""
        if self._fingerprint is None:
            self._fingerprint = self._reader.fingerprint()
        return self._fingerprint

    def verify_unchanged(self) -> None:
        """Refuse (``ConfigError``, one line naming the file) a file of the stack edited since
        its fingerprint was taken, or the file under a memory-mapped array (its values hashed
        again); an array held in memory only is not checked again."""
        if self._reader.inputs is not None:
            self.fingerprint  # noqa: B018 - taken now if it was not yet
            self._reader.inputs.verify_unchanged()
        elif getattr(self._reader, "mapping", None) is not None:
            self._verify_mapping()

    def _verify_mapping(self) -> None:
        from torchstereo.errors import ConfigError

        taken = self.fingerprint
        where = f"{self.where} (mapped from {self._reader.mapped_file})"
        cut = self._reader.mapping_readable()
        if cut is not None:
            raise ConfigError(
                f"{where} can no longer be read since the run began ({cut}); nothing was written"
            )
        if self._reader.fingerprint() != taken:
            raise ConfigError(
                f"{where} changed during the run: its content differs from the one the run "
                "started with, so the result would mix both; nothing was written. Rerun once "
                "the file is final"
            )

    def __repr__(self) -> str:
        shape = self.item_shape
        return f"ImageStack({self.where!r}, n={self.n}, layout={self.layout!r}, item={shape})"

"""Atomic file replacement: write beside the target, fsync, then ``os.replace``.

Every file of a run folder (``results.h5``, checkpoints) is written here, so that:

- a reader never sees a partial file: the data go to a temporary file ``.NAME.XXXXXXXX.tmp``
  in the target's folder, which replaces ``NAME`` only once it is complete and on disk;
- a failed write leaves the previous file intact and removes its temporary file; a full disk
  (``ENOSPC``, ``EDQUOT``, or torch's short-write ``RuntimeError``) becomes one
  :class:`DiskFullError` naming the file;
- files get the mode an ordinary ``open()`` gives (``0o666`` less the umask, and the folder's
  default ACL), so colleagues sharing a folder can read them;
- the temporary files of a write that was killed are removed by the next write of the same
  file, and when a run takes its folder's lock (:func:`remove_stale_in`): a temporary file of
  the same target older than this process (which cannot belong to a live write of this
  process, and belongs to a killed one unless two processes write the same file at once).
  Temporary files of other targets are never touched.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import time
from collections.abc import Iterator
from pathlib import Path

_DISK_FULL_ERRNOS = {errno.ENOSPC} | ({errno.EDQUOT} if hasattr(errno, "EDQUOT") else set())
# What torch.save (PyTorchStreamWriter) and HDF5 say when a write comes up short.
_SHORT_WRITE = re.compile(
    r"unexpected pos|file write failed|No space left on device|quota exceeded"
)
_ERRNO_IN_TEXT = re.compile(r"errno = (\d+)")  # HDF5 quotes the system's error code
_TMP_SUFFIX = ".tmp"
_TMP_RANDOM = r"[a-z0-9_]{8}"  # this helper's (and tempfile.mkstemp's) random part


class DiskFullError(OSError):
    """A write failed because the disk (or the user's quota) is full.

    ``str(error)`` is one line naming the file; the previous version of the file, if any, is
    intact and nothing half-written is left behind, so a rerun after freeing space resumes.
    """

    def __init__(self, path: str | os.PathLike, code: int = errno.ENOSPC) -> None:
        super().__init__(code, os.strerror(code), str(path))
        self.path = Path(path)

    def __str__(self) -> str:
        return (
            f"cannot write {self.path}: the disk is full ({self.strerror.lower()}); free some "
            "space or choose another folder, then rerun"
        )

    def __reduce__(self):  # picklable across processes despite the custom signature
        return (type(self), (str(self.path), self.errno))


def disk_full(err: BaseException, path: str | os.PathLike) -> DiskFullError | None:
    """The :class:`DiskFullError` that ``err`` (raised writing ``path``) stands for, or ``None``."""
    if isinstance(err, DiskFullError):
        return err
    if isinstance(err, OSError) and err.errno in _DISK_FULL_ERRNOS:
        return DiskFullError(path, err.errno)
    if isinstance(err, (OSError, RuntimeError)):
        text = str(err)
        quoted = _ERRNO_IN_TEXT.search(text)
        if quoted is not None:  # the cause is named: trust it
            code = int(quoted.group(1))
            return DiskFullError(path, code) if code in _DISK_FULL_ERRNOS else None
        match = _SHORT_WRITE.search(text)
        if match is not None:
            quota = "quota" in match.group(0)
            return DiskFullError(path, errno.EDQUOT if quota else errno.ENOSPC)
    return None


def _errno_of(err: BaseException) -> int | None:
    """The system's error code of ``err``, also where HDF5 quotes it in its message."""
    code = getattr(err, "errno", None)
    if code is None:
        quoted = _ERRNO_IN_TEXT.search(str(err))
        code = int(quoted.group(1)) if quoted else None
    return code


def _process_start() -> float:
    """When this process started (seconds since the epoch); the import time where unknown."""
    now = time.time()
    try:
        with open(f"/proc/{os.getpid()}/stat") as handle:
            ticks = int(handle.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/stat") as handle:
            boot = next(int(line.split()[1]) for line in handle if line.startswith("btime "))
        start = boot + ticks / os.sysconf("SC_CLK_TCK")
        return min(start, now) - 1.0  # btime is whole seconds: err towards older
    except (OSError, ValueError, IndexError, StopIteration, AttributeError):
        return now


_PROCESS_START = _process_start()


def temporary_names(target: str) -> re.Pattern:
    """The names of this helper's temporary files for targets whose names match the regular
    expression ``target`` (``re.escape(name)`` for one file)."""
    return re.compile(rf"\.(?:{target})\.{_TMP_RANDOM}{re.escape(_TMP_SUFFIX)}")


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files that killed writes of ``path`` left in its folder.

    Only this helper's own names for the same target (``.NAME.XXXXXXXX.tmp``) are considered,
    and only those last modified before this process started: a live write of this process is
    newer, and a write of another file has another name. Returns the files removed.
    """
    path = Path(path)
    return remove_stale_in(path.parent, re.escape(path.name))


def remove_stale_in(folder: str | os.PathLike, targets: str) -> list[Path]:
    """:func:`remove_stale_temporaries` for every target in ``folder`` whose name matches the
    regular expression ``targets``: a run calls it when it takes its folder's lock, so that a
    write killed there (``kill -9``) leaves nothing behind even if that file is never written
    again."""
    pattern = temporary_names(targets)
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        if not pattern.fullmatch(entry.name):
            continue
        try:
            if entry.is_file(follow_symlinks=False) and entry.stat().st_mtime < _PROCESS_START:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:  # gone meanwhile, or not ours to remove: leave it
            continue
    return removed


def _create_temporary(path: Path) -> Path:
    """A new empty file ``.NAME.XXXXXXXX.tmp`` beside ``path``, with the mode ``open()`` gives."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        random = secrets.token_hex(4)  # 8 characters of [0-9a-f] ⊂ _TMP_RANDOM
        tmp = path.with_name(f".{path.name}.{random}{_TMP_SUFFIX}")
        try:
            fd = os.open(tmp, flags, 0o666)  # the kernel applies the umask (and default ACLs)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name beside {path}")


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every system can open a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success it replaces ``path`` atomically.

    A crash or kill at any point leaves either the old file or the new one, never a partial file
    under the final name (``os.replace`` is atomic on POSIX and Windows within one file system).
    A full disk raises :class:`DiskFullError` (module docstring); any failure removes the
    temporary file and leaves ``path`` as it was.
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path)
        tmp = _create_temporary(path)
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
        tmp = None
        _fsync_folder(path.parent)
    except (OSError, RuntimeError) as err:
        full = disk_full(err, path)
        if full is None and _errno_of(err) == errno.EFBIG:  # a file-size limit (ulimit -f)
            raise OSError(errno.EFBIG, os.strerror(errno.EFBIG), str(path)) from err
        if full is None or full is err:
            raise
        raise full from err
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.unlink()


def _write_all(fd: int, data: memoryview) -> None:
    """Write every byte of ``data`` to ``fd`` (``os.write`` may write fewer)."""
    while data:
        written = os.write(fd, data)
        data = data[written:]


def atomic_write(path: str | os.PathLike, data: bytes | bytearray | memoryview) -> Path:
    """Replace ``path`` atomically by the bytes ``data`` (as :func:`atomic_path`); returns it."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_BINARY", 0))
        try:
            _write_all(fd, memoryview(data).cast("B"))
        finally:
            os.close(fd)
    return path

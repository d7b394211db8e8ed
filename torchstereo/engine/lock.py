"""One run at a time per run folder: an exclusive lock held for the whole run.

The command line takes the lock before Hydra writes anything into the run folder
(:func:`claim_run_folder`, called when Hydra's run starts): a second run locked out of a busy
folder leaves its ``.hydra/`` files and log alone. :func:`run <torchstereo.runner.run>` then
holds the same lock (:class:`RunFolderLock` takes over the claimed one).
"""

from __future__ import annotations

import errno
import logging
import os
from pathlib import Path

log = logging.getLogger("torchstereo")

LOCK_NAME = ".torchstereo.lock"


class RunFolderBusyError(RuntimeError):
    """Another process holds the run folder's lock."""


class RunFolderLinkError(RunFolderBusyError):
    """The run folder holds a symbolic link where the run writes or deletes files."""


#: What a run writes, overwrites or deletes in its folder (and in each grid point's folder).
RUN_FILES = (LOCK_NAME, "checkpoints", "results.h5", "tensorboard", "torchstereo.log", ".hydra")


def refuse_links(folder: str | os.PathLike) -> None:
    """Refuse a run folder where a file or folder the run writes or deletes is a symbolic link
    (:data:`RUN_FILES`, the checkpoints inside ``checkpoints/``, and the same in each subfolder
    of a grid): following it would overwrite or delete files outside the run folder."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    places = [folder, *(entry for entry in folder.iterdir() if _real_dir(entry))]
    for place in places:
        for name in RUN_FILES:
            path = place / name
            if path.is_symlink():
                raise RunFolderLinkError(
                    f"{path} is a symbolic link; a run never writes or deletes through links "
                    "(it would touch files outside the run folder): remove the link or choose "
                    "another run folder"
                )
        checkpoints = place / "checkpoints"
        if _real_dir(checkpoints):
            for entry in checkpoints.iterdir():
                if entry.is_symlink():
                    raise RunFolderLinkError(
                        f"{entry} is a symbolic link; a run never writes or deletes through "
                        "links: remove it or choose another run folder"
                    )


#: The files of a run folder that are written atomically (torchstereo.io._atomic), as regular
#: expressions: the results, and every rank's checkpoints of every pass.
ATOMIC_FILES = {".": r"results\.h5", "checkpoints": r"(?:[a-z]+-)?rank\d+\.pt"}


def remove_killed_writes(folder: str | os.PathLike) -> list[Path]:
    """Remove what writes killed in the run folder left (``.results.h5.XXXXXXXX.tmp``, the
    same of checkpoints), in it and in each grid point's subfolder: the holder of the lock is
    the only writer there, so such a file older than this process belongs to a dead one."""
    from torchstereo.io._atomic import remove_stale_in

    folder = Path(folder)
    removed: list[Path] = []
    for place in [folder, *(entry for entry in folder.iterdir() if _real_dir(entry))]:
        for sub, names in ATOMIC_FILES.items():
            where = place / sub
            if _real_dir(where):
                removed += remove_stale_in(where, names)
    if removed:
        log.info("removed %d temporary file(s) of killed writes in %s", len(removed), folder)
    return removed


def _real_dir(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink()


class RunFolderLock:
    """Exclusive ``flock`` on ``<folder>/.torchstereo.lock``, which names the holder's PID.

    Two runs writing one folder would mix their checkpoints, TensorBoard events and results.
    The lock lives as long as the process holds the file open, so a killed run releases it
    by itself; the file stays behind, empty of meaning until locked again. Only the process
    that launches a run takes it (rank 0 of a script-launched multi-process run).

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as folder, RunFolderLock(folder):
        ...     pass
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.path = Path(folder) / LOCK_NAME
        self._fd: int | None = None
        #: True when the folder cannot be written (a read-only folder holding a finished run,
        #: which can only be read back): nothing was locked, and nothing may be written.
        self.read_only = False

    def __enter__(self) -> RunFolderLock:
        claimed = _CLAIMED.pop(_key(self.path.parent), None)
        if claimed is not None:  # the command line took it before Hydra wrote its files
            self._fd, self.read_only = claimed._fd, claimed.read_only
            if self._fd is not None:
                remove_killed_writes(self.path.parent)
            return self
        self._acquire()
        if self._fd is not None:
            remove_killed_writes(self.path.parent)
        return self

    def _acquire(self) -> None:
        try:
            import fcntl
        except ImportError:  # no flock on this platform: run unguarded, but say so
            log.warning("cannot lock %s on this platform; do not start a second run there",
                        self.path.parent)  # fmt: skip
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            refuse_links(self.path.parent)
            flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
            fd = os.open(self.path, flags, 0o666)
        except OSError as error:
            if error.errno in _READ_ONLY and _holds_finished_run(self.path.parent):
                self.read_only = True  # reading back needs no lock: nobody can write there
                return
            raise _folder_error(error, self.path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunFolderBusyError(
                f"{self.path.parent} is in use by another torchstereo run (PID {holder}); wait "
                "for it to finish, or choose another run folder (hydra.run.dir=... or output_dir)"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None


class RunFolderReadOnlyError(PermissionError):
    """The run folder (or its parent) cannot be written, and holds no finished run to read."""

    def __init__(self, folder: str | os.PathLike, code: int = errno.EACCES) -> None:
        super().__init__(code, os.strerror(code), str(folder))
        self.folder = Path(folder)

    def __str__(self) -> str:
        return (
            f"cannot write the run folder {self.folder} ({self.strerror.lower()}): choose a "
            "folder you can write (hydra.run.dir=... on the command line, output_dir in Python)"
        )

    def __reduce__(self):
        return (type(self), (str(self.folder), self.errno))


_READ_ONLY = {errno.EACCES, errno.EPERM, errno.EROFS}


def _holds_finished_run(folder: Path) -> bool:
    """Whether ``folder`` (or one grid point's subfolder) holds a complete ``results.h5``."""
    from torchstereo.io.results import is_complete

    try:
        candidates = [folder / "results.h5", *folder.glob("*/results.h5")]
        return any(is_complete(path) for path in candidates)
    except OSError:
        return False


def _folder_error(error: OSError, lock: Path) -> OSError:
    """The one-line error for a run folder or lock file that cannot be made."""
    from torchstereo.io._atomic import disk_full

    full = disk_full(error, lock)
    if full is not None:
        return full
    if error.errno in _READ_ONLY:
        return RunFolderReadOnlyError(lock.parent, error.errno)
    return error


#: Locks taken by :func:`claim_run_folder`, by folder, until the run takes them over.
_CLAIMED: dict[str, RunFolderLock] = {}


def _key(folder: str | os.PathLike) -> str:
    return os.path.abspath(folder)


def claim_run_folder(folder: str | os.PathLike) -> RunFolderLock | None:
    """Lock ``folder`` now, for the run this process starts there later (which takes the lock
    over): the command line calls it before Hydra writes ``.hydra/`` and the log into the
    folder. ``None`` in a worker rank (:func:`worker_rank`), whose rank 0 holds the lock.
    Raises as :class:`RunFolderLock` does."""
    if not launches_ranks():
        return None
    lock = RunFolderLock(folder)
    lock._acquire()  # what killed writes left is removed when the run takes the lock over
    _CLAIMED[_key(folder)] = lock
    return lock


def claim_or_exit(folder: str | os.PathLike, config=None) -> None:
    """:func:`claim_run_folder` for the command line: a busy, unwritable or full folder is one
    line on stderr and exit code 1 (Hydra turns a callback's exceptions into warnings). A
    read-only folder holding a finished run is read back: Hydra's ``config`` (the run's, before
    its job starts) is then told to write neither ``.hydra/`` nor the log file there."""
    import sys

    try:
        lock = claim_run_folder(folder)
    except (RunFolderBusyError, OSError) as error:
        print(f"torchstereo: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    if lock is not None and lock.read_only and config is not None:
        _write_nothing(config)


def _write_nothing(config) -> None:
    """Hydra's run settings without the files it writes into the run folder."""
    from omegaconf import open_dict, read_write

    with read_write(config.hydra), open_dict(config.hydra):
        config.hydra.output_subdir = None
        logging_cfg = config.hydra.job_logging
        for name, handler in list((logging_cfg.get("handlers") or {}).items()):
            if "FileHandler" in str(handler.get("class", "")):
                del logging_cfg.handlers[name]
                for owner in [
                    logging_cfg.get("root"),
                    *(logging_cfg.get("loggers") or {}).values(),
                ]:
                    if owner is not None and name in (owner.get("handlers") or []):
                        owner.handlers = [h for h in owner.handlers if h != name]


def worker_rank() -> int | None:
    """This process's rank (0 for rank 0, > 0 for the others) if a launcher started it as one
    of several processes of one run, else ``None``.

    Recognised are the launchers' whole environments, not a lone variable left in a shell:
    torchrun (``TORCHELASTIC_RUN_ID`` with ``RANK`` and ``WORLD_SIZE`` > 1), ``srun`` with
    several tasks (``SLURM_PROCID`` with ``SLURM_NTASKS`` > 1 and a ``SLURM_STEP_ID``), and
    Lightning Fabric's own script launcher (``LOCAL_RANK`` and ``NODE_RANK`` with
    ``WORLD_SIZE`` > 1 and the ``MASTER_ADDR``/``MASTER_PORT`` of rank 0).
    """
    env = os.environ

    def number(name: str) -> int | None:
        try:
            return int(env.get(name, ""))
        except ValueError:
            return None

    world = number("WORLD_SIZE")
    if env.get("TORCHELASTIC_RUN_ID") and world and world > 1 and number("RANK") is not None:
        return number("RANK")
    tasks = number("SLURM_NTASKS")
    if tasks and tasks > 1 and "SLURM_STEP_ID" in env and number("SLURM_PROCID") is not None:
        return number("SLURM_PROCID")
    local, node = number("LOCAL_RANK"), number("NODE_RANK")
    if world and world > 1 and local is not None and node is not None:
        if env.get("MASTER_ADDR") and env.get("MASTER_PORT"):
            return local if node == 0 else node * world + local  # > 0 on every other node
    return None


def launches_ranks() -> bool:
    """True unless this process is a non-zero rank started by a launcher (torchrun, SLURM,
    Lightning's script launcher: :func:`worker_rank`), whose rank 0 holds the lock. A ``RANK``
    or ``SLURM_PROCID`` left in the environment of a single-process run does not skip it."""
    return not worker_rank()

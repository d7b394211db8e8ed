"""One run at a time per run folder: an exclusive lock held for the whole run."""

from __future__ import annotations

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

    def __enter__(self) -> RunFolderLock:
        try:
            import fcntl
        except ImportError:  # no flock on this platform: run unguarded, but say so
            log.warning("cannot lock %s on this platform; do not start a second run there",
                        self.path.parent)  # fmt: skip
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        refuse_links(self.path.parent)
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
        fd = os.open(self.path, flags, 0o666)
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
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None


def launches_ranks() -> bool:
    """True unless this process is a non-zero rank started by an outside launcher (torchrun,
    SLURM), whose rank 0 holds the lock."""
    for name in ("RANK", "SLURM_PROCID"):
        if os.environ.get(name, "0") not in ("", "0"):
            return False
    return True

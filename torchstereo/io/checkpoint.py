"""Run checkpoints: everything needed to continue an interrupted run exactly.

A checkpoint holds the accumulator states (float64 moments), the number of batches each rank has
finished and a fingerprint of the configuration that produced them. It is written with
:func:`torchstereo.io._atomic.atomic_write`, so a kill during the write leaves the previous
checkpoint intact; a checkpoint whose fingerprint differs from the current run is never loaded.

A checkpoint can neither lie nor run code:

- the file is ``torch.save`` of plain data only (nested dicts, lists and tuples of ints, floats,
  strings, booleans, ``None`` and CPU tensors), read back with ``torch.load(weights_only=True)``,
  which refuses anything else, so a planted pickle is never executed;
- ``checksum`` is a keyed hash, HMAC-SHA-256, of the version, fingerprint and state (every
  tensor's dtype, shape and bytes, every key and value; :func:`state_checksum`), verified on
  load, so a flipped bit in a stored tensor is caught, and so is a forged file: a plain hash
  can be recomputed by anyone who edits the state, the keyed one only with the key.

The key (:func:`checkpoint_key`) is 32 random bytes of this user, in
``$XDG_CACHE_HOME/torchstereo/checkpoint.key`` (``~/.cache`` when unset), created on first use
with mode 0600. A checkpoint written under another key (another user or machine, a copied or
forged file) does not verify, so it restarts the run instead of resuming it. Where the key
cannot be kept (a read-only cache folder, a key file that is not this user's private regular
file) one warning says so and the process uses a key of its own: its checkpoints resume only in
the same process, never stale.

A checkpoint that cannot be read or fails its checksum (flipped bytes, truncated, empty, garbage,
a pickle, an older format, another key) is reported in one warning naming the file, and
:func:`load_checkpoint` returns ``None``: the run restarts from zero, never from bad state.
"""

from __future__ import annotations

import hashlib
import hmac
import io
import logging
import os
import secrets
import stat
import struct
import warnings
from pathlib import Path
from typing import Any

import torch

from torchstereo.io._atomic import atomic_write, temporary_names

CHECKPOINT_VERSION = 3
#: The key file's name in the user's cache folder (module docstring).
KEY_NAME = "checkpoint.key"
KEY_BYTES = 32

log = logging.getLogger("torchstereo")


def checkpoint_path(run_dir: str | os.PathLike, rank: int, tag: str = "") -> Path:
    """Path of rank ``rank``'s checkpoint inside ``run_dir`` (``tag`` names a separate pass,
    such as template training)."""
    return Path(run_dir) / "checkpoints" / f"{tag}rank{rank}.pt"


def _plain(value: Any, where: str) -> Any:
    """``value`` as plain data a ``weights_only`` load accepts: tensors detached, contiguous and
    on the CPU; NumPy scalars as Python numbers. Anything else raises ``TypeError``."""
    if isinstance(value, torch.Tensor):
        tensor = value.detach().to("cpu")
        whole = tensor.untyped_storage().nbytes() == tensor.numel() * tensor.element_size()
        return (
            tensor
            if tensor.is_contiguous() and whole
            else tensor.clone(memory_format=torch.contiguous_format)
        )  # a view would save its whole storage
    if value is None or type(value) in (bool, int, float, str):
        return value
    for kind in (bool, int, float, str):  # subclasses such as numpy.float64: the plain type
        if isinstance(value, kind):
            return kind(value)
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise TypeError(f"checkpoint state {where}: keys must be strings; got {key!r}")
            out[key] = _plain(item, f"{where}/{key}")
        return out
    if isinstance(value, (list, tuple)):
        items = [_plain(item, f"{where}[{i}]") for i, item in enumerate(value)]
        return items if isinstance(value, list) else tuple(items)
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # a NumPy scalar
        return _plain(value.item(), where)
    raise TypeError(
        f"checkpoint state {where} is a {type(value).__name__}: a checkpoint stores only dicts, "
        "lists, tuples, tensors, numbers, strings and None"
    )


def _digest(value: Any, h: Any) -> None:
    """Feed ``value`` to the hash ``h`` unambiguously (type tags, lengths, then contents)."""
    if isinstance(value, torch.Tensor):
        data = value.detach().to("cpu").contiguous().reshape(-1)
        h.update(b"T" + str(value.dtype).encode() + b"|" + repr(tuple(value.shape)).encode())
        h.update(memoryview(data.view(torch.uint8).numpy()))
    elif value is None:
        h.update(b"N")
    elif isinstance(value, bool):
        h.update(b"B1" if value else b"B0")
    elif isinstance(value, int):
        text = str(value).encode()
        h.update(b"I" + struct.pack("<Q", len(text)) + text)
    elif isinstance(value, float):
        h.update(b"F" + struct.pack("<d", value))
    elif isinstance(value, str):
        text = value.encode()
        h.update(b"S" + struct.pack("<Q", len(text)) + text)
    elif isinstance(value, dict):
        h.update(b"D" + struct.pack("<Q", len(value)))
        for key in sorted(value):
            _digest(key, h)
            _digest(value[key], h)
    elif isinstance(value, (list, tuple)):
        h.update((b"L" if isinstance(value, list) else b"U") + struct.pack("<Q", len(value)))
        for item in value:
            _digest(item, h)
    else:
        raise TypeError(f"cannot checksum a {type(value).__name__}")


def key_path() -> Path:
    """Where this user's checkpoint key is kept: ``$XDG_CACHE_HOME/torchstereo/checkpoint.key``,
    ``~/.cache/torchstereo/checkpoint.key`` when ``XDG_CACHE_HOME`` is unset."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "torchstereo" / KEY_NAME


_keys: dict[Path, bytes] = {}  # key file → its key, read once per process


def checkpoint_key() -> bytes:
    """This user's checkpoint key (module docstring): read from :func:`key_path`, or created
    there on first use (mode 0600, written whole before it appears under its name)."""
    path = key_path()
    key = _keys.get(path)
    if key is None:
        try:
            key = _read_key(path)
            if key is None:
                key = _create_key(path)
        except (OSError, ValueError) as err:
            reason = err.strerror if isinstance(err, OSError) and err.strerror else err
            log.warning(
                "cannot keep the checkpoint key %s (%s); this process signs its checkpoints "
                "with a key of its own, so a later run restarts instead of resuming",
                path, reason,
            )  # fmt: skip
            key = secrets.token_bytes(KEY_BYTES)
        _keys[path] = key
    return key


def _read_key(path: Path) -> bytes | None:
    """The key in ``path``, ``None`` when there is none; ``ValueError`` when the file is not
    this user's private regular file of :data:`KEY_BYTES` bytes (never followed as a link)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        return None
    except OSError as err:
        if os.path.islink(path):
            raise ValueError("it is a symbolic link") from err
        raise
    with os.fdopen(fd, "rb") as handle:
        info = os.fstat(handle.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise ValueError("it is not a regular file")
        if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
            raise ValueError("it belongs to another user")
        if info.st_mode & 0o077:
            raise ValueError(f"others may read it (mode {stat.filemode(info.st_mode)})")
        key = handle.read(KEY_BYTES + 1)
    if len(key) != KEY_BYTES:
        raise ValueError(f"it holds {len(key)} bytes, not {KEY_BYTES}")
    return key


def _create_key(path: Path) -> bytes:
    """A new key in ``path``: written to a private temporary file, then linked under its name,
    so that two processes creating it at once agree on one key (the loser reads the winner's)."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = secrets.token_bytes(KEY_BYTES)
    partial = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(
        partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600
    )
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(key)
            handle.flush()
            os.fsync(handle.fileno())
        try:
            os.link(partial, path)
        except FileExistsError:
            key = _read_key(path)
            if key is None:
                raise
    finally:
        os.unlink(partial)
    return key


def state_checksum(version: int, fingerprint: str, state: Any) -> str:
    """HMAC-SHA-256 (hex) of a checkpoint's version, fingerprint and state under this user's
    :func:`checkpoint_key`."""
    h = hmac.new(checkpoint_key(), b"torchstereo-checkpoint\0", hashlib.sha256)
    _digest({"version": version, "fingerprint": fingerprint, "state": state}, h)
    return h.hexdigest()


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any], *, fingerprint: str) -> None:
    """Write ``state`` atomically, tagged with the run's configuration ``fingerprint``.

    Raises :class:`~torchstereo.io.DiskFullError` when the disk is full (the previous
    checkpoint is then intact), ``TypeError`` when ``state`` holds something other than plain
    data (module docstring).
    """
    plain = _plain(state, "")
    payload = {
        "version": CHECKPOINT_VERSION,
        "fingerprint": fingerprint,
        "state": plain,
        "checksum": state_checksum(CHECKPOINT_VERSION, fingerprint, plain),
    }
    buffer = io.BytesIO()  # serialised in memory: only a plain write can fail on disk
    torch.save(payload, buffer)
    atomic_write(path, buffer.getbuffer())


class DamagedCheckpoint(Exception):
    """Why a checkpoint file cannot be used (one line)."""


def read_verified(path: str | os.PathLike) -> dict[str, Any]:
    """The verified payload of the checkpoint file ``path`` (``version``, ``fingerprint``,
    ``state``); raises :class:`DamagedCheckpoint` saying why not, ``OSError`` when it cannot be
    read at all."""
    path = Path(path)
    if path.stat().st_size == 0:
        raise DamagedCheckpoint("the file is empty")
    try:
        with warnings.catch_warnings():  # torch's remarks on a foreign file: the reason says it
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any failure to parse is damage
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        if len(first) > 160:
            first = first[:157] + "..."
        raise DamagedCheckpoint(f"unreadable: {type(err).__name__}: {first}") from err
    if not isinstance(payload, dict) or not {"version", "fingerprint", "state"} <= set(payload):
        raise DamagedCheckpoint("not a torchstereo checkpoint")
    if payload["version"] != CHECKPOINT_VERSION:
        raise DamagedCheckpoint(
            f"format version {payload['version']!r}, this torchstereo writes {CHECKPOINT_VERSION}"
        )
    try:
        expected = state_checksum(payload["version"], payload["fingerprint"], payload["state"])
    except TypeError as err:
        raise DamagedCheckpoint(f"unexpected content ({err})") from err
    checksum = payload.get("checksum")
    if not isinstance(checksum, str) or not hmac.compare_digest(checksum, expected):
        raise DamagedCheckpoint(
            "its keyed checksum does not verify: the file was altered, or written under "
            f"another key (another user or machine; this user's key is {key_path()})"
        )
    return payload


def load_checkpoint(path: str | os.PathLike, *, fingerprint: str) -> dict[str, Any] | None:
    """The saved state, or ``None`` when there is none, it belongs to another configuration or
    it is damaged (module docstring; a damaged one is reported in one warning)."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        payload = read_verified(path)
    except (DamagedCheckpoint, OSError) as err:
        reason = err if isinstance(err, DamagedCheckpoint) else f"cannot read it: {err}"
        log.warning("ignoring checkpoint %s (%s); the run restarts from zero", path, reason)
        return None
    if payload["fingerprint"] != fingerprint:
        log.info("checkpoint %s belongs to another configuration; starting from zero", path)
        return None
    return payload["state"]


def remove_checkpoints(run_dir: str | os.PathLike) -> list[Path]:
    """Delete the checkpoints of a finished run: ``run_dir/checkpoints/*.pt`` with the
    temporary files of their writes, then the folder if that left it empty. Other files are
    left alone, and so is a ``checkpoints`` that is a symbolic link (its target is not the run's
    to delete). Returns the files removed (none when there is no such folder)."""
    folder = Path(run_dir) / "checkpoints"
    removed: list[Path] = []
    if not folder.is_dir() or folder.is_symlink():  # never delete through a link
        return removed
    temporary = temporary_names(r".+\.pt")
    for entry in sorted(folder.iterdir()):
        ours = entry.name.endswith(".pt") or temporary.fullmatch(entry.name)
        if ours and entry.is_file() and not entry.is_symlink():
            entry.unlink(missing_ok=True)
            removed.append(entry)
    try:
        folder.rmdir()
    except OSError:
        pass  # not empty: something that is not ours
    return removed

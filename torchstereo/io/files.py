"""Fingerprints of input files: a run's identity covers the content of the data it reads.

A configuration names a user file by its path; the same path holding other data must not count
as the same run (a finished run folder or a checkpoint would return the old numbers).
:func:`file_fingerprint` hashes what the file holds:

- a file of at most :data:`FULL_HASH_BYTES` is hashed whole (with its size), so its fingerprint
  changes with any byte and only then: a copy of the file, with any time stamp, has the same one;
- a larger file is hashed by its size, its modification time ``st_mtime_ns``, its first and last
  :data:`BLOCK_BYTES` (the header and the end) and :data:`SAMPLED_BLOCKS` blocks spread evenly
  in between. Sampling cannot see every change, so the time stamp stands for the rest: rewriting
  the file changes the fingerprint, and so does touching or copying it without its time stamps
  (the run then counts as another one: safe, never stale).

Each file is read once per process for an unchanged ``os.stat`` (device, inode, size,
modification and change times); later calls return the stored value.
"""

from __future__ import annotations

import hashlib
import os
import struct
from pathlib import Path

FULL_HASH_BYTES = 64 * 2**20
BLOCK_BYTES = 2**20
SAMPLED_BLOCKS = 64
_READ_BYTES = 8 * 2**20

_cache: dict[tuple, str] = {}


def _identity(stat: os.stat_result, path: Path) -> tuple:
    return (str(path), stat.st_dev, stat.st_ino, stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns)


def file_fingerprint(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of the content of the file ``path`` (module docstring: what is hashed).

    Raises ``ValueError`` naming the path when it is not a readable file.
    """
    path = Path(path).resolve()
    try:
        stat = path.stat()
    except OSError as err:
        raise ValueError(f"cannot fingerprint {path}: {err.strerror or err}") from err
    if not path.is_file():
        raise ValueError(f"cannot fingerprint {path}: not a file")
    key = _identity(stat, path)
    cached = _cache.get(key)
    if cached is not None:
        return cached
    size = stat.st_size
    h = hashlib.sha256(b"torchstereo-file\0")
    try:
        with open(path, "rb") as handle:
            if size <= FULL_HASH_BYTES:
                h.update(b"full" + struct.pack("<Q", size))
                for chunk in iter(lambda: handle.read(_READ_BYTES), b""):
                    h.update(chunk)
            else:
                h.update(b"sampled" + struct.pack("<Qq", size, stat.st_mtime_ns))
                last = size - BLOCK_BYTES
                offsets = [
                    round(i * last / (SAMPLED_BLOCKS + 1)) for i in range(SAMPLED_BLOCKS + 2)
                ]
                for offset in offsets:
                    handle.seek(offset)
                    h.update(struct.pack("<Q", offset) + handle.read(BLOCK_BYTES))
    except OSError as err:
        raise ValueError(f"cannot fingerprint {path}: {err.strerror or err}") from err
    digest = h.hexdigest()
    _cache[key] = digest
    return digest

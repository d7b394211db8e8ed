"""Results, checkpoints and TensorBoard logging for observer runs.

- :mod:`torchstereo.io.results`: ``results.h5`` (schema: docs/design.md, Results file),
  written atomically.
- :mod:`torchstereo.io.checkpoint`: atomic, versioned, checksummed run checkpoints for resume
  (plain data only, read with ``weights_only=True``).
- :mod:`torchstereo.io.files`: :func:`file_fingerprint`, a hash of an input file's content.
- :mod:`torchstereo.io.tensorboard`: a thin rank-zero TensorBoard logger.

A full disk at any of these writes raises :class:`DiskFullError` (an ``OSError`` whose message
is one line naming the file); the previous file is left intact.
"""

from torchstereo.io._atomic import DiskFullError
from torchstereo.io.checkpoint import load_checkpoint, remove_checkpoints, save_checkpoint
from torchstereo.io.files import file_fingerprint
from torchstereo.io.results import read_results, write_results

__all__ = [
    "DiskFullError",
    "file_fingerprint",
    "load_checkpoint",
    "read_results",
    "remove_checkpoints",
    "save_checkpoint",
    "write_results",
]

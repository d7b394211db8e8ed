"""Results, checkpoints and TensorBoard logging for observer runs.

- :mod:`torchstereo.io.results`: ``results.h5`` (schema: docs/design.md, Results file),
  written atomically.
- :mod:`torchstereo.io.checkpoint`: atomic, versioned run checkpoints for resume.
- :mod:`torchstereo.io.tensorboard`: a thin rank-zero TensorBoard logger.
"""

from torchstereo.io.checkpoint import load_checkpoint, save_checkpoint
from torchstereo.io.results import read_results, write_results

__all__ = ["load_checkpoint", "read_results", "save_checkpoint", "write_results"]

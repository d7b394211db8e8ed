"""``roc.csv``: the empirical ROC curve of an observer's test decision variables.

Columns ``fpr,tpr,threshold``, one row per point of :func:`torchstereo.stats.roc.roc_curve`,
from (0, 0) at threshold ``inf`` to (1, 1) at the smallest value; numbers written with 17
significant digits so that they read back exactly. Written atomically (:mod:`._atomic`).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from torchstereo.io._atomic import atomic_write
from torchstereo.stats.roc import roc_curve

__all__ = ["ROC_COLUMNS", "write_roc_csv"]

ROC_COLUMNS = ("fpr", "tpr", "threshold")


def write_roc_csv(path: str | os.PathLike, t_absent, t_present) -> Path:
    """Write the ROC curve of ``t_absent`` (m,) against ``t_present`` (n,) to ``path``.

    The decision variables are checked as in :func:`~torchstereo.stats.roc.roc_curve` before
    anything is written. Returns the path.
    """
    fpr, tpr, thresholds = roc_curve(t_absent, t_present)
    text = io.StringIO()
    np.savetxt(
        text,
        np.column_stack([fpr, tpr, thresholds]),
        fmt="%.17g",
        delimiter=",",
        header=",".join(ROC_COLUMNS),
        comments="",
    )
    return atomic_write(path, text.getvalue().encode("ascii"))

"""What the machine can hold: the memory budget that every size check weighs against."""

from __future__ import annotations

import math
import os

__all__ = ["default_budget"]


def default_budget() -> float:
    """80% of the physical memory (bytes), or ∞ where the platform does not tell."""
    try:
        return 0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return math.inf

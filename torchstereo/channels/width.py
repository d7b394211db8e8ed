"""The Laguerre–Gauss channel width from the signal's size, by LCD_CT's rule.

LCD_CT's ``measure_LCD.m`` sets the LG CHO's channel width from each insert's truth mask,

    a = ⅔ · D,

``D`` the larger side, in pixels, of the bounding box of the mask (``get_insert_radius.m``,
which despite its name returns this diameter; the Python port says so). The other channel
sets (Gabor, DoG) and the NPWE observer keep their fixed parameters there.

A Gaussian signal ``A exp(−r²/(2v))`` (variance ``v`` pixels², the ``variance`` of
``conf/signal/gaussian2d.yaml``) has no edge, so it is given the diameter of the disk with the
same second moment: a disk of diameter D has ``⟨r²⟩ = D²/8`` and the Gaussian ``⟨r²⟩ = 2v``, so

    D = 4 √v,      a = ⅔ · 4 √v = (8/3) √v ≈ 2.67 σ.

(For reference: at ``a = √(2π) σ ≈ 2.51 σ`` the first LG channel is the signal itself.)
"""

from __future__ import annotations

import math

import numpy as np

#: LCD_CT's ratio of LG channel width to insert diameter (``measure_LCD.m``).
WIDTH_PER_DIAMETER = 2.0 / 3.0


def insert_diameter(mask) -> int:
    """LCD_CT's insert "radius": the larger bounding-box side, in pixels, of ``mask [H, W]``.

    Every non-zero pixel belongs to the insert (as ``regionprops`` treats a logical mask).
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be a 2D array [H, W]; got shape {m.shape}")
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask has no non-zero pixel: the insert's size is undefined")
    return int(max(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1))


def gaussian_diameter(variance: float) -> float:
    """``D = 4√v``: the diameter of the disk with the second moment of a Gaussian of variance v."""
    if isinstance(variance, bool) or not (math.isfinite(variance) and variance > 0):
        raise ValueError(f"variance must be a positive number of pixels²; got {variance!r}")
    return 4.0 * math.sqrt(float(variance))


def channel_width_for_signal(
    *, diameter: float | None = None, variance: float | None = None
) -> float:
    """LCD_CT's LG channel width ``a = ⅔ D`` (pixels) for a signal of diameter ``D``.

    Give exactly one of:
        diameter: the insert's diameter in pixels (e.g. :func:`insert_diameter` of its mask);
        variance: the variance ``v`` (pixels²) of a Gaussian signal, ``D = 4√v``
            (:func:`gaussian_diameter`).
    """
    if (diameter is None) == (variance is None):
        raise ValueError("give exactly one of diameter (pixels) or variance (pixels²)")
    if variance is not None:
        diameter = gaussian_diameter(variance)
    if isinstance(diameter, bool) or not (math.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter must be a positive number of pixels; got {diameter!r}")
    return WIDTH_PER_DIAMETER * float(diameter)

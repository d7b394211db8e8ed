"""The paper's display amplitudes a′ and data units (docs/design.md, Units).

The paper renders on an 8-bit display after mapping the data to N(128, 32) (mean 128, standard
deviation 32 grey levels) and quotes amplitudes a′ on a 0–1 scale of that range (1 = full
white = 255 levels; section 2.4). One data unit (one standard deviation of the unit white
noise) is therefore 32 grey levels = 32/255 of the display range, and an *amplitude* (a
difference of values, e.g. a signal or lump height) of a′ display units is ``a′ · 255 / 32``
data units. The offset 128 does not enter: these helpers convert amplitudes, not absolute
grey levels.
"""

from __future__ import annotations

import torch

__all__ = ["DATA_PER_DISPLAY", "data_to_display", "display_to_data"]

#: Data units per display unit: 255 grey levels / 32 grey levels per data unit.
DATA_PER_DISPLAY = 255.0 / 32.0


def display_to_data(a):
    """Amplitude a′ on the paper's 0–1 display scale → data units: ``a′ · 255 / 32``.

    Works on floats and tensors.

    Example (the paper's numbers):
        >>> display_to_data(0.05)  # smallest Stereo_V signal amplitude
        0.3984375
        >>> round(display_to_data(0.03), 10)  # lump amplitude
        0.2390625
        >>> display_to_data(0.09)
        0.7171875
    """
    if isinstance(a, torch.Tensor):
        return a * DATA_PER_DISPLAY
    return float(a) * DATA_PER_DISPLAY


def data_to_display(x):
    """Amplitude in data units → the paper's 0–1 display scale: ``x · 32 / 255``.

    Example:
        >>> data_to_display(0.3984375)
        0.05
        >>> data_to_display(1.0)  # one standard deviation of unit white noise
        0.12549019607843137
    """
    if isinstance(x, torch.Tensor):
        return x / DATA_PER_DISPLAY
    return float(x) / DATA_PER_DISPLAY

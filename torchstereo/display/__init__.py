"""torchstereo.display: the display operator T (Eq. 7, 17), composable ``T = Tₙ ∘ … ∘ T₁``.

- :class:`Identity` — the paper's T (Eq. 17, ``L = g′``);
- :class:`LuminanceLUT`, :class:`GSDF` — luminance response (measured table or DICOM PS3.14);
- :class:`Quantize` — float → integer gray levels (8 or 10 bits);
- :class:`Crosstalk` — leakage between the eyes' views, constant or per pixel;
- :class:`DisplayNoise` — additive, luminance-dependent display noise, reproducible per image;
- :class:`Compose` — composition (matrix = product of the members' matrices).
"""

from .base import Compose, DisplayOperator, Identity
from .crosstalk import Crosstalk
from .luminance import GSDF, LuminanceLUT, gsdf_jnd_index, gsdf_luminance
from .noise import DisplayNoise
from .quantize import Quantize, gray_mapping

__all__ = [
    "Compose",
    "Crosstalk",
    "DisplayNoise",
    "DisplayOperator",
    "GSDF",
    "Identity",
    "LuminanceLUT",
    "Quantize",
    "gray_mapping",
    "gsdf_jnd_index",
    "gsdf_luminance",
]

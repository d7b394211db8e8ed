"""Quantisation to integer gray levels: the float → integer step of the paper's GPU pipeline.

The paper's display shows data x (data units, white noise N(0, 1)) as gray levels
``G = 128 + 32·x`` on an 8-bit range (docs/design.md, Units) and notes that "quantization issues
can also add numerical errors depending on the float to int conversions" (Section 2.1).
:class:`Quantize` models that step: ``G = clamp(offset + scale·x, 0, 2ᵇ − 1)`` is rounded to
an integer level and returned in data units, ``x_q = (round(G) − offset)/scale``, so that it
composes with the operators that expect data units (``GSDF``, ``LuminanceLUT``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor

from torchstereo._validate import IndexLike, check_images

from .base import DisplayOperator


def gray_mapping(
    bits: int, gray_offset: float | None = None, gray_scale: float | None = None
) -> tuple[float, float, int]:
    """Resolve the data → gray-level map ``G = offset + scale·x`` of a ``bits``-bit display.

    Defaults scale with the bit depth so that the paper's 8-bit mapping N(128, 32) keeps its
    place on the range: ``offset = 2^(bits−1)`` (128 for 8 bits, 512 for 10) and
    ``scale = 2^bits / 8`` (32 for 8 bits, 128 for 10).

    Returns:
        ``(offset, scale, max_level)`` with ``max_level = 2^bits − 1``.
    """
    if isinstance(bits, bool) or int(bits) != bits or not 1 <= bits <= 16:
        raise ValueError(
            f"bits must be an integer in [1, 16] (8 or 10 for most displays); got {bits!r}"
        )
    bits = int(bits)
    max_level = 2**bits - 1
    offset = float(2 ** (bits - 1)) if gray_offset is None else float(gray_offset)
    scale = float(2**bits) / 8.0 if gray_scale is None else float(gray_scale)
    if not 0.0 <= offset <= max_level:
        raise ValueError(f"gray_offset must lie in [0, {max_level}] for {bits} bits; got {offset}")
    if not scale > 0.0 or scale == float("inf"):
        raise ValueError(f"gray_scale must be a positive finite number; got {scale}")
    return offset, scale, max_level


class Quantize(DisplayOperator):
    """Quantise data to ``bits``-bit gray levels and return them in data units.

    ``G = clamp(gray_offset + gray_scale·x, 0, 2ᵇ − 1)``, ``level = round(G)``,
    output ``(level − gray_offset)/gray_scale``. Values beyond the display range saturate.

    Not linear (rounding and clipping), hence no ``matrix``; not differentiable either: its
    gradient is zero almost everywhere (no straight-through estimator is applied).

    Args:
        bits: bit depth of the display, in [1, 16] (8 and 10 are the usual ones).
        gray_offset: gray level of data value 0; default ``2^(bits−1)`` (128 for 8 bits).
        gray_scale: gray levels per data unit; default ``2^bits/8`` (32 for 8 bits), the
            paper's N(128, 32) mapping.
        rounding: ``"nearest"`` (round half up, ``floor(G + 0.5)``, as a GPU's normalised
            float → unsigned-integer conversion) or ``"truncate"`` (``floor(G)``, a C cast).

    Example:
        >>> import torch
        >>> from torchstereo.display import Quantize
        >>> Quantize(bits=8)(torch.tensor([0.0, 0.01, 0.02, 10.0]).view(1, 1, 1, 4))
        tensor([[[[0.0000, 0.0000, 0.0312, 3.9688]]]])
    """

    is_linear = False
    preserves_identical_views = True

    def __init__(
        self,
        *,
        bits: int = 8,
        gray_offset: float | None = None,
        gray_scale: float | None = None,
        rounding: Literal["nearest", "truncate"] = "nearest",
    ) -> None:
        super().__init__()
        self.gray_offset, self.gray_scale, self.max_level = gray_mapping(
            bits, gray_offset, gray_scale
        )
        self.bits = int(bits)
        if rounding not in ("nearest", "truncate"):
            raise ValueError(f"rounding must be 'nearest' or 'truncate'; got {rounding!r}")
        self.rounding = rounding

    def _levels(self, images: Tensor) -> Tensor:
        """Integer-valued float64 gray levels (the arithmetic in float64 decides ties exactly)."""
        gray = (images.double() * self.gray_scale + self.gray_offset).clamp_(0.0, self.max_level)
        if self.rounding == "nearest":
            return gray.add_(0.5).floor_().clamp_(max=self.max_level)
        return gray.floor_()

    def levels(self, images: Tensor) -> Tensor:
        """Integer gray levels ``Tensor[B, views, H, W]`` (int32) of data-unit ``images``."""
        check_images(images)
        return self._levels(images).to(torch.int32)

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        check_images(images)
        levels = self._levels(images)
        return levels.sub_(self.gray_offset).div_(self.gray_scale).to(images.dtype)

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        raise ValueError(
            "Quantize is not linear (rounding and clipping) and has no matrix; use an "
            "empirical estimator, or leave quantisation out of an analytic observer"
        )

    def extra_repr(self) -> str:
        return (
            f"bits={self.bits}, gray_offset={self.gray_offset}, gray_scale={self.gray_scale}, "
            f"rounding={self.rounding!r}"
        )

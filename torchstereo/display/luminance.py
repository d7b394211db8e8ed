"""Luminance response of the display: gray level → luminance (cd/m²).

Two members of T (Eq. 7) that turn data into the luminance L the observer receives:

- :class:`GSDF`: a display calibrated to the DICOM Grayscale Standard Display Function
  (PS3.14), between ``l_min`` and ``l_max`` with ambient light ``ambient``;
- :class:`LuminanceLUT`: a measured gray level → luminance table, loaded from a CSV file.

Both take data units, map them to (continuous) driving levels with the display's gray mapping
``G = offset + scale·x`` (see :func:`torchstereo.display.gray_mapping`; the paper's N(128, 32)
for 8 bits), clip to the driving range, and return luminance in cd/m². They do not round:
put ``Quantize`` before them (``Compose([Quantize(bits=8), GSDF(bits=8)])``) for a display
driven by integer levels. Both are non-linear, hence have no matrix.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor

from torchstereo._validate import IndexLike, check_images

from .base import DisplayOperator
from .quantize import gray_mapping

# DICOM PS3.14 (2004 and later), Section 7: log10 L(j) = (a + c·x + e·x² + g·x³ + m·x⁴) /
# (1 + b·x + d·x² + f·x³ + h·x⁴ + k·x⁵), x = ln j, JND index j ∈ [1, 1023].
_GSDF_A = -1.3011877
_GSDF_B = -2.5840191e-2
_GSDF_C = 8.0242636e-2
_GSDF_D = -1.0320229e-1
_GSDF_E = 1.3646699e-1
_GSDF_F = 2.8745620e-2
_GSDF_G = -2.5468404e-2
_GSDF_H = -3.1978977e-3
_GSDF_K = 1.2992634e-4
_GSDF_M = 1.3635334e-3
# Its published inverse: j(L) = Σₖ cₖ·(log10 L)ᵏ, k = 0 … 8 (A … I in PS3.14).
_GSDF_INVERSE = (
    71.498068,
    94.593053,
    41.912053,
    9.8247004,
    0.28175407,
    -1.1878455,
    -0.18014349,
    0.14710899,
    -0.017046845,
)
#: JND index range of the GSDF.
GSDF_JND_RANGE = (1.0, 1023.0)


def _as_float64(x: Tensor | float) -> Tensor:
    if isinstance(x, Tensor):
        return x.to(torch.float64)
    return torch.as_tensor(x, dtype=torch.float64)


def gsdf_luminance(jnd: Tensor | float) -> Tensor:
    """DICOM GSDF luminance (cd/m²) of JND index ``jnd`` ∈ [1, 1023] (PS3.14, Eq. 1).

    ``L(1) ≈ 0.0500`` and ``L(1023) ≈ 3993.3`` cd/m². Returns float64.
    """
    j = _as_float64(jnd)
    lo, hi = GSDF_JND_RANGE
    if j.numel() and (bool((j < lo).any()) or bool((j > hi).any()) or bool(j.isnan().any())):
        raise ValueError(
            f"jnd must lie in [{lo:g}, {hi:g}]; got values in "
            f"[{float(j.min()):g}, {float(j.max()):g}]"
        )
    return _gsdf_luminance(j)


def _gsdf_luminance(j: Tensor) -> Tensor:
    """:func:`gsdf_luminance` of float64 ``j`` without the range check (a device→host copy)."""
    x = torch.log(j)
    num = _GSDF_A + x * (_GSDF_C + x * (_GSDF_E + x * (_GSDF_G + x * _GSDF_M)))
    den = 1.0 + x * (_GSDF_B + x * (_GSDF_D + x * (_GSDF_F + x * (_GSDF_H + x * _GSDF_K))))
    return torch.pow(10.0, num / den)


#: Luminance range of the GSDF (cd/m²): ``(L(1), L(1023))``.
GSDF_LUMINANCE_RANGE = (float(gsdf_luminance(1.0)), float(gsdf_luminance(1023.0)))


def gsdf_jnd_index(luminance: Tensor | float, *, exact: bool = False) -> Tensor:
    """JND index of ``luminance`` (cd/m²), defined for ``L(1) ≤ luminance ≤ L(1023)``.

    ``exact=False`` (default) evaluates PS3.14's published inverse polynomial, which inverts
    :func:`gsdf_luminance` to within 0.1 JND over the whole range (0.05 to 3993.3 cd/m²).
    ``exact=True`` inverts :func:`gsdf_luminance` itself by bisection (monotone in j) to
    round-off. Returns float64.
    """
    lum = _as_float64(luminance)
    lo, hi = GSDF_LUMINANCE_RANGE
    # 1e-9 relative slack: the published endpoints are L(1) and L(1023) to rounding.
    bad = (lum < lo * (1 - 1e-9)) | (lum > hi * (1 + 1e-9)) | lum.isnan()
    if lum.numel() and bool(bad.any()):
        raise ValueError(
            f"luminance must lie in [{lo:.4g}, {hi:.6g}] cd/m² (the GSDF range); got values in "
            f"[{float(lum.min()):g}, {float(lum.max()):g}]"
        )
    if exact:
        a = torch.full_like(lum, GSDF_JND_RANGE[0])
        b = torch.full_like(lum, GSDF_JND_RANGE[1])
        for _ in range(64):  # interval 1022·2⁻⁶⁴: below float64 resolution
            mid = 0.5 * (a + b)
            below = gsdf_luminance(mid) < lum
            a = torch.where(below, mid, a)
            b = torch.where(below, b, mid)
        return 0.5 * (a + b)
    y = torch.log10(lum)
    out = torch.zeros_like(y)
    for c in reversed(_GSDF_INVERSE):
        out = out * y + c
    return out


class GSDF(DisplayOperator):
    """Display calibrated to the DICOM GSDF: equal driving-level steps are equal JND steps.

    For driving level ``d`` ∈ [0, 2ᵇ − 1] (the gray mapping of the data, clipped):
    ``j(d) = j_min + d/(2ᵇ − 1)·(j_max − j_min)`` with ``j_min = j(l_min + ambient)`` and
    ``j_max = j(l_max + ambient)`` (the exact inverse of the GSDF, so that the end levels show
    ``l_min + ambient`` and ``l_max + ambient``), and the output is the GSDF luminance
    ``L(j(d))``. As in AAPM TG18 calibration, the ambient luminance is reflected light that
    adds to the emitted luminance, so the perceptually linearised quantity is the luminance at
    the eye, ``L_emitted + ambient``; that is what is returned.

    Non-linear (no ``matrix``); differentiable inside the driving range.

    Args:
        l_min: emitted luminance of the lowest driving level, cd/m² (> 0).
        l_max: emitted luminance of the highest driving level, cd/m² (> l_min).
        ambient: ambient luminance reflected by the screen, cd/m² (≥ 0).
            ``l_min + ambient`` and ``l_max + ambient`` must lie within the GSDF range
            [0.05, 3993.3] cd/m².
        bits: bit depth of the driving levels (range ``0 … 2ᵇ − 1``).
        gray_offset, gray_scale: data → driving-level map (defaults: the paper's
            N(128, 32) for 8 bits, scaled with ``bits``).

    Example:
        >>> import torch
        >>> from torchstereo.display import GSDF
        >>> t = GSDF(l_min=0.5, l_max=300.0)
        >>> lum = t(torch.tensor([-4.0, 3.984375]).view(1, 1, 1, 2))  # levels 0 and 255
        >>> [round(v, 2) for v in lum.flatten().tolist()]
        [0.5, 300.0]
    """

    preserves_identical_views = True

    def __init__(
        self,
        *,
        l_min: float = 0.5,
        l_max: float = 300.0,
        ambient: float = 0.0,
        bits: int = 8,
        gray_offset: float | None = None,
        gray_scale: float | None = None,
    ) -> None:
        super().__init__()
        self.gray_offset, self.gray_scale, self.max_level = gray_mapping(
            bits, gray_offset, gray_scale
        )
        self.bits = int(bits)
        lo, hi = GSDF_LUMINANCE_RANGE
        if not math.isfinite(ambient) or ambient < 0.0:
            raise ValueError(f"ambient must be a finite luminance ≥ 0 cd/m²; got {ambient}")
        if not (math.isfinite(l_min) and l_min > 0.0):
            raise ValueError(f"l_min must be a positive luminance in cd/m²; got {l_min}")
        if not (math.isfinite(l_max) and l_max > l_min):
            raise ValueError(f"l_max must be a finite luminance above l_min={l_min}; got {l_max}")
        if l_min + ambient < lo or l_max + ambient > hi:
            raise ValueError(
                f"l_min + ambient and l_max + ambient must lie in the GSDF range "
                f"[{lo:.4g}, {hi:.6g}] cd/m²; got {l_min + ambient:g} and {l_max + ambient:g}"
            )
        self.l_min, self.l_max, self.ambient = float(l_min), float(l_max), float(ambient)
        self.jnd_min = float(gsdf_jnd_index(self.l_min + self.ambient, exact=True))
        self.jnd_max = float(gsdf_jnd_index(self.l_max + self.ambient, exact=True))

    def jnd_of_levels(self, levels: Tensor) -> Tensor:
        """JND index (float64) of driving levels ``levels`` ∈ [0, 2ᵇ − 1]."""
        d = _as_float64(levels)
        return self.jnd_min + d / self.max_level * (self.jnd_max - self.jnd_min)

    def luminance_of_levels(self, levels: Tensor) -> Tensor:
        """Luminance at the eye (cd/m², float64) of driving levels ``levels``."""
        d = _as_float64(levels)
        if d.numel() and (bool((d < 0).any()) or bool((d > self.max_level).any())):
            raise ValueError(f"levels must lie in [0, {self.max_level}]")
        return gsdf_luminance(self.jnd_of_levels(d))

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        check_images(images)
        d = (self.gray_offset + self.gray_scale * images.double()).clamp(0.0, self.max_level)
        # Clamped levels have JND indices in [jnd_min, jnd_max], inside the GSDF's range, so
        # the per-batch range check (a device→host copy) is skipped; a NaN passes through to
        # the accumulator, which refuses it.
        return _gsdf_luminance(self.jnd_of_levels(d)).to(images.dtype)

    def extra_repr(self) -> str:
        return f"l_min={self.l_min}, l_max={self.l_max}, ambient={self.ambient}, bits={self.bits}"


def _read_lut_csv(path: Path) -> list[tuple[float, float]]:
    """Rows ``(gray level, luminance)`` of a CSV file; one optional header line; ``#`` comments."""
    if not path.is_file():
        raise ValueError(f"csv_path {str(path)!r} is not a file")
    rows: list[tuple[float, float]] = []
    with path.open(newline="") as fh:
        for line_no, row in enumerate(csv.reader(fh), start=1):
            cells = [c.strip() for c in row]
            if not cells or all(not c for c in cells) or cells[0].startswith("#"):
                continue
            if len(cells) < 2:
                raise ValueError(
                    f"{path}: line {line_no} must have two columns (gray level, luminance cd/m²)"
                )
            try:
                rows.append((float(cells[0]), float(cells[1])))
            except ValueError:
                if rows:
                    raise ValueError(f"{path}: line {line_no} is not numeric: {row!r}") from None
                # a header line before the first numeric row
    return rows


class LuminanceLUT(DisplayOperator):
    """Measured luminance response: piecewise-linear interpolation of a gray → cd/m² table.

    The data are mapped to driving levels with the gray mapping (continuous), clipped to the
    table's first and last gray levels, and interpolated linearly between table entries (an
    integer-level input, after ``Quantize``, reads the table exactly).

    Non-linear (no ``matrix``).

    Args:
        csv_path: CSV file with two columns, gray level and luminance (cd/m²); an optional
            header line and ``#`` comment lines are skipped. Either this or ``table``.
        table: the same as a list of ``[gray level, luminance]`` pairs.
        bits, gray_offset, gray_scale: data → driving-level map as in ``Quantize``; the table's
            gray levels must lie in ``[0, 2ᵇ − 1]``, strictly increasing, at least two rows,
            luminances finite and ≥ 0.

    Example:
        >>> import torch
        >>> from torchstereo.display import LuminanceLUT
        >>> t = LuminanceLUT(table=[[0, 0.5], [255, 255.5]])
        >>> t(torch.zeros(1, 1, 1, 1)).item()  # data 0 is level 128
        128.5
    """

    preserves_identical_views = True

    def __init__(
        self,
        *,
        csv_path: str | Path | None = None,
        table: Sequence[Sequence[float]] | None = None,
        bits: int = 8,
        gray_offset: float | None = None,
        gray_scale: float | None = None,
    ) -> None:
        super().__init__()
        self.gray_offset, self.gray_scale, self.max_level = gray_mapping(
            bits, gray_offset, gray_scale
        )
        self.bits = int(bits)
        if (csv_path is None) == (table is None):
            raise ValueError("give exactly one of csv_path (a CSV file) and table (rows)")
        source = f"csv_path {str(csv_path)!r}" if csv_path is not None else "table"
        if csv_path is not None:
            rows = _read_lut_csv(Path(csv_path))
        else:
            rows = [tuple(float(v) for v in r) for r in table]  # type: ignore[union-attr]
            if any(len(r) != 2 for r in rows):
                raise ValueError("table rows must be [gray level, luminance] pairs")
        data = torch.tensor(rows, dtype=torch.float64).reshape(-1, 2)
        gray, lum = data[:, 0], data[:, 1]
        if gray.numel() < 2:
            raise ValueError(f"{source} must hold at least two (gray, luminance) rows")
        if not bool(torch.isfinite(data).all()):
            raise ValueError(f"{source} holds non-finite values")
        if bool((gray[1:] <= gray[:-1]).any()):
            raise ValueError(f"{source}: gray levels must be strictly increasing")
        if float(gray[0]) < 0 or float(gray[-1]) > self.max_level:
            raise ValueError(
                f"{source}: gray levels must lie in [0, {self.max_level}] for {bits} bits; "
                f"got [{float(gray[0]):g}, {float(gray[-1]):g}]"
            )
        if bool((lum < 0).any()):
            raise ValueError(f"{source}: luminances must be ≥ 0 cd/m²")
        self.register_buffer("gray_levels", gray.contiguous())
        self.register_buffer("luminance", lum.contiguous())
        self.csv_path = None if csv_path is None else str(csv_path)

    def luminance_of_levels(self, levels: Tensor) -> Tensor:
        """Interpolated luminance (float64) of driving levels (clipped to the table)."""
        g, lum = self.gray_levels, self.luminance
        d = _as_float64(levels).to(g.device).clamp(float(g[0]), float(g[-1]))
        k = (torch.searchsorted(g, d.contiguous(), right=True) - 1).clamp(0, g.numel() - 2)
        t = (d - g[k]) / (g[k + 1] - g[k])
        return lum[k] + t * (lum[k + 1] - lum[k])

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        check_images(images)
        d = self.gray_offset + self.gray_scale * images.double()
        return self.luminance_of_levels(d).to(images.dtype)

    def extra_repr(self) -> str:
        return f"entries={self.gray_levels.numel()}, bits={self.bits}, csv_path={self.csv_path!r}"

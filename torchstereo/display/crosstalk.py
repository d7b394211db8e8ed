"""Crosstalk between the eyes' views of a stereoscopic display.

A fraction of each eye's image leaks into the other eye (the paper's Section 4 lists
"artificial or measured crosstalk functions" as uses of T). With left = view 0 and
right = view 1:

    L′ = (1 − c_rl)·L + c_rl·R        (the left eye sees a fraction c_rl of the right image)
    R′ = (1 − c_lr)·R + c_lr·L        (the right eye sees a fraction c_lr of the left image)

``c`` is a constant or a per-pixel map ``[H, W]``. The mixing is a fixed matrix, so
:class:`Crosstalk` is linear and exposes it. Applied to luminance (after ``GSDF`` or
``LuminanceLUT``) it is the physical leakage of light; applied to data units it is the same
formula on the displayed values.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchstereo._validate import IndexLike, check_image_shape, check_images

from .base import DisplayOperator, sparse_coo


def _coefficient(value: float | Tensor, name: str) -> Tensor:
    c = torch.as_tensor(value, dtype=torch.float64)
    if c.ndim not in (0, 2):
        raise ValueError(
            f"{name} must be a number or a per-pixel map [H, W]; got shape {tuple(c.shape)}"
        )
    if not bool(torch.isfinite(c).all()) or bool((c < 0).any()) or bool((c > 1).any()):
        raise ValueError(f"{name} must lie in [0, 1] (a leakage fraction)")
    return c


def _read_map(path: Path) -> tuple[Tensor, Tensor]:
    """``(left_to_right, right_to_left)`` from ``.npy`` (``[H, W]``, ``[2, H, W]``) or ``.csv``."""
    if not path.is_file():
        raise ValueError(f"map_path {str(path)!r} is not a file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
    elif suffix == ".csv":
        arr = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    else:
        raise ValueError(f"map_path {str(path)!r}: expected a .npy or .csv file")
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 2:
        m = torch.from_numpy(arr.copy())
        return m, m
    if arr.ndim == 3 and arr.shape[0] == 2:
        return torch.from_numpy(arr[0].copy()), torch.from_numpy(arr[1].copy())
    raise ValueError(
        f"map_path {str(path)!r} must hold a map [H, W] (both directions) or [2, H, W] "
        f"(left_to_right, right_to_left); got shape {arr.shape}"
    )


class Crosstalk(DisplayOperator):
    """Leakage between the left (view 0) and right (view 1) images, constant or per pixel.

    ``L′ = (1 − c_rl)·L + c_rl·R``, ``R′ = (1 − c_lr)·R + c_lr·L``. Needs at least two views;
    views beyond the first two (a multi-view display, or the slices of the ``"volume"`` method)
    pass unchanged — adjacent-view crosstalk of multi-view displays is not modelled.

    Linear: ``matrix`` is the mixing matrix over ``L = Lˡ ⊕ Lʳ ⊕ …`` (Eq. 21).

    Args:
        left_to_right: fraction ``c_lr`` ∈ [0, 1] of the left image seen by the right eye; a
            number or (from Python) a tensor ``[H, W]``.
        right_to_left: fraction ``c_rl`` seen by the left eye; ``None`` (default) = symmetric,
            ``c_rl = c_lr``.
        map_path: a measured per-pixel map instead of the constants: ``.npy`` holding ``[H, W]``
            (both directions) or ``[2, H, W]`` (``c_lr``, ``c_rl``), or a ``.csv`` grid ``[H, W]``
            (both directions). It replaces ``left_to_right``; giving ``right_to_left`` as well
            is refused as ambiguous.

    Example:
        >>> import torch
        >>> from torchstereo.display import Crosstalk
        >>> x = torch.stack([torch.ones(1, 1), torch.zeros(1, 1)]).view(1, 2, 1, 1)
        >>> Crosstalk(left_to_right=0.1, right_to_left=0.2)(x).flatten().tolist()
        [0.800000011920929, 0.10000000149011612]
    """

    is_linear = True
    #: L = R gives L′ = (1 − c)L + cL = L: equal views stay equal, whatever c.
    preserves_identical_views = True

    def __init__(
        self,
        *,
        left_to_right: float | Tensor = 0.02,
        right_to_left: float | Tensor | None = None,
        map_path: str | Path | None = None,
    ) -> None:
        super().__init__()
        if map_path is not None:
            if right_to_left is not None:
                raise ValueError("give right_to_left or map_path, not both (map_path holds both)")
            c_lr, c_rl = _read_map(Path(map_path))
            c_lr = _coefficient(c_lr, f"map_path {str(map_path)!r}")
            c_rl = _coefficient(c_rl, f"map_path {str(map_path)!r}")
        else:
            c_lr = _coefficient(left_to_right, "left_to_right")
            c_rl = (
                c_lr.clone()
                if right_to_left is None
                else _coefficient(right_to_left, "right_to_left")
            )
        self.map_path = None if map_path is None else str(map_path)
        if map_path is not None:
            from torchstereo.io.files import file_fingerprint

            self.content_fingerprint = file_fingerprint(map_path)
        self.register_buffer("left_to_right", c_lr)
        self.register_buffer("right_to_left", c_rl)

    def _maps(self, h: int, w: int) -> tuple[Tensor, Tensor]:
        """``(c_lr, c_rl)`` broadcast to ``[H, W]`` float64, checking map shapes."""
        out = []
        for name in ("left_to_right", "right_to_left"):
            c = getattr(self, name)
            if c.ndim == 2 and tuple(c.shape) != (h, w):
                raise ValueError(
                    f"crosstalk map {name} has shape {tuple(c.shape)} but the images are {h}×{w}"
                    + (f" (map_path {self.map_path!r})" if self.map_path else "")
                )
            out.append(c.expand(h, w))
        return out[0], out[1]

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        _, v, h, w = check_images(images)
        if v < 2:
            raise ValueError(f"Crosstalk needs at least 2 views (left, right); got {v}")
        c_lr, c_rl = (c.to(device=images.device, dtype=images.dtype) for c in self._maps(h, w))
        left, right = images[:, 0], images[:, 1]
        # L′ = (1 − c)L + cR written as L + c(R − L): exact (bit for bit) when L = R.
        diff = right - left
        mixed = torch.stack([left + c_rl * diff, right - c_lr * diff], dim=1)
        return torch.cat([mixed, images[:, 2:]], dim=1) if v > 2 else mixed

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        v, h, w = check_image_shape(image_shape)
        if v < 2:
            raise ValueError(f"Crosstalk needs at least 2 views (left, right); got {v}")
        c_lr, c_rl = (c.reshape(-1) for c in self._maps(h, w))
        p = h * w
        k = torch.arange(p, dtype=torch.int64)
        rest = torch.arange(2 * p, v * p, dtype=torch.int64)
        rows = torch.cat([k, k, p + k, p + k, rest])
        cols = torch.cat([k, p + k, p + k, k, rest])
        vals = torch.cat(
            [1 - c_rl, c_rl, 1 - c_lr, c_lr, torch.ones(rest.numel(), dtype=torch.float64)]
        )
        return sparse_coo(rows, cols, vals, v * p)

    def extra_repr(self) -> str:
        def show(c: Tensor) -> str:
            return f"map{tuple(c.shape)}" if c.ndim else f"{float(c):g}"

        return f"left_to_right={show(self.left_to_right)}, right_to_left={show(self.right_to_left)}"

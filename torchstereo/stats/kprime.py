"""Stationary covariance view K′ (paper Eq. 25–27, Fig. 7 and 11).

For an image of ``height`` rows and ``width`` columns, flattened row by row (pixel (y, x) has
index ``y·width + x``), K′ averages the covariance over all pixel pairs with the same offset:

    K′[dy, dx] = mean over (y, x) with both pixels inside of  K[(y, x), (y + dy, x + dx)],

dy ∈ (−height, height), dx ∈ (−width, width); the pair count is (height − |dy|)(width − |dx|)
(Eq. 26–27). The returned array is ``(2·height − 1, 2·width − 1)`` with the zero offset at the
centre ``[height − 1, width − 1]``, rows = vertical offsets, so that ``imshow`` shows it the way
the image is shown. K′[0, 0] is the mean of diag K; K′ is point symmetric,
K′[−dy, −dx] = K′[dy, dx], because K is symmetric. (The paper's Eq. 25 prints the summand as
``K_{i+p, i+qn}``; the pairs meant are ``(i, i + p + q·n)`` with p the offset along a row and q
across rows, which is what is computed here.)

A stereo data vector (left image then right, Eq. 21) is the row-by-row flattening of the two
views stacked vertically, left above right, as in Fig. 7 and 11: at β = 0 white noise shows
three spots, the centre and the left–right correlation at dy = ±height.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["kprime", "kprime_stereo"]


def _check(covariance, width: int, height: int) -> Tensor:
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
    covariance = torch.as_tensor(covariance)
    p = width * height
    if covariance.shape != (p, p):
        raise ValueError(
            f"covariance must have shape (width·height, width·height) = ({p}, {p}); "
            f"got {tuple(covariance.shape)}"
        )
    return covariance.to(torch.float64)


def kprime(covariance, width: int, height: int) -> Tensor:
    """K′ of one ``height × width`` image (Eq. 25–27): float64 ``(2·height − 1, 2·width − 1)``.

    With K seen as ``K[y, x, y′, x′]``, the pairs of a vertical offset dy are the dy-th block
    diagonal, ``B_dy[x, x′] = Σ_y K[y, x, y + dy, x′]`` (one strided sum), and K′[dy, dx] sums
    the entries of ``B_dy`` with ``x′ − x = dx`` (an ``index_add_`` over width² entries): one
    pass over the p² entries, without the p² bin indices of a single ``index_add_``.

    Example:
        >>> kprime(torch.eye(6), width=3, height=2)
        tensor([[0., 0., 0., 0., 0.],
                [0., 0., 1., 0., 0.],
                [0., 0., 0., 0., 0.]], dtype=torch.float64)
    """
    covariance = _check(covariance, width, height)
    device = covariance.device
    blocks = covariance.reshape(height, width, height, width)
    x = torch.arange(width, device=device)
    bins = (x[None, :] - x[:, None] + width - 1).reshape(-1)  # x′ − x, from 0
    sums = torch.zeros(2 * height - 1, 2 * width - 1, dtype=torch.float64, device=device)
    for dy in range(-(height - 1), height):
        block = blocks.diagonal(offset=dy, dim1=0, dim2=2).sum(-1)  # (x, x′) summed over y
        sums[dy + height - 1].index_add_(0, bins, block.reshape(-1))
    dy = torch.arange(-(height - 1), height, device=device)
    dx = torch.arange(-(width - 1), width, device=device)
    counts = (height - dy.abs())[:, None] * (width - dx.abs())[None, :]
    return sums / counts


def kprime_stereo(covariance, width: int, height: int, n_views: int = 2) -> Tensor:
    """K′ of ``n_views`` images of ``height × width`` stacked vertically (left above right).

    ``covariance`` is ``(n_views·height·width)²`` for the data vector view 0, view 1, … (each row
    by row). Returns float64 ``(2·n_views·height − 1, 2·width − 1)``.
    """
    if isinstance(n_views, bool) or not isinstance(n_views, int) or n_views < 1:
        raise ValueError(f"n_views must be an integer >= 1; got {n_views!r}")
    if isinstance(height, bool) or not isinstance(height, int) or height < 1:
        raise ValueError(f"height must be an integer >= 1; got {height!r}")
    return kprime(covariance, width, n_views * height)

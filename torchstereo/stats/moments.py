"""Streaming first and second moments of flattened images (paper Eq. 24, Section 2.5).

The covariance of the observer's data vector L (p pixels, left view then right view) is

    K_L = M / (n − 1),   M = Σᵢ (Lⁱ − L̄)(Lⁱ − L̄)ᵀ                     (Eq. 24)

accumulated batch by batch with the Chan–Golub–LeVeque pairwise update: a batch X (b × p,
upcast to float64) contributes its own mean x̄_b and centred scatter C_b = (X − x̄_b)ᵀ(X − x̄_b),
and two summaries (n_a, μ_a, M_a), (n_b, μ_b, M_b) merge as

    δ = μ_b − μ_a,  n = n_a + n_b,  μ = μ_a + δ·n_b/n,  M = M_a + M_b + δδᵀ·n_a·n_b/n.

Raw sums (E[xxᵀ] − E[x]E[x]ᵀ) are never formed: with the paper's display shift N(128, 32)
they would lose about eight significant digits to cancellation.

The numerics are pure functions (:func:`batch_moments`, :func:`merge_moments` as the readable
reference; :func:`chan_update_` and :func:`merge_scatter_` as the fast in-place kernels);
:class:`CovarianceAccumulator` only holds the state.

Offsets. The moments are kept about a shift, the mean of the accumulator's first batch: the
rows are folded in as ``x − shift``. Data with a large common offset (a display level, or 1e12
on a unit signal) then keep their digits in the mean, where the difference of two class means
is formed (:func:`mean_difference`), instead of losing them to the rounding of a mean near the
offset; the merge re-expresses the other side's mean about this side's shift.

Memory. The state is p² + p float64 numbers, 8·p·(p + 1) bytes, plus a chunk workspace of
(chunk_rows + 1)·p float64 during an update:

    p (pixels)        state         example
    2,048             33.6 MB       32×32 stereo pair (the paper)
    8,192             537 MB        64×64 stereo pair
    32,768            8.6 GB        128×128 stereo pair
    131,072           137 GB        256×256 stereo pair (needs channels)

The constructor refuses, before allocating, when this exceeds ``max_bytes``.
:meth:`CovarianceAccumulator.sync` gathers the scatter in row blocks, so it needs about one
more state's worth of memory per process, not one per rank.

Fast path. The scatter of a chunk is a symmetric rank-b product; only the upper block
triangle is computed (row panels ``M[i, i:] += Z[:, i]ᵀ Z[:, i:]``, about 0.55 of a full GEMM
for the eleven panels of p = 2048), and the Chan cross term δδᵀ·n_a n_b/n is folded into the
same GEMM as one extra row √(n_a n_b/n)·δ appended to the centred chunk. The stored matrix
therefore holds valid values in its upper triangle only; :meth:`CovarianceAccumulator.scatter`
mirrors it.
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchstereo.stats.threads import one_thread

__all__ = [
    "DEFAULT_MAX_BYTES",
    "Moments",
    "batch_moments",
    "merge_moments",
    "chan_update_",
    "merge_scatter_",
    "symmetric_from_upper",
    "mean_difference",
    "CovarianceAccumulator",
]

DEFAULT_MAX_BYTES = 2**31
"""Default memory budget of one accumulator (2 GiB: p up to about 16,000)."""

#: Bounds of the column-block width of the upper-triangular panel GEMMs (:func:`_panels`).
_PANEL_MIN, _PANEL_MAX = 192, 512
_SYNC_ROWS_FLOATS = 2**22  # float64 elements per rank in one gathered row block of the scatter


class Moments(NamedTuple):
    """Summary of n samples: count, float64 mean ``(p,)`` and centred scatter ``(p, p)``."""

    n: int
    mean: Tensor
    scatter: Tensor


def _check_batch(x: Tensor | np.ndarray, p: int | None = None) -> Tensor:
    """``x`` as a ``(b, p)`` real tensor; a NumPy array is viewed as one (no copy)."""
    if isinstance(x, np.ndarray):
        if x.dtype.kind not in "biuf":
            raise ValueError(f"x must be a real numeric array of shape (b, p); got dtype {x.dtype}")
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, Tensor):
        raise ValueError(
            f"x must be a torch.Tensor or a NumPy array of shape (b, p); got {type(x).__name__}"
        )
    if x.dim() != 2:
        raise ValueError(
            f"x must have shape (b, p) (one flattened image per row); got {tuple(x.shape)}"
        )
    if p is not None and x.shape[1] != p:
        raise ValueError(f"x must have shape (b, {p}); got {tuple(x.shape)}")
    if x.is_complex():
        raise ValueError(f"x must be real; got dtype {x.dtype}")
    return x


def batch_moments(x: Tensor | np.ndarray) -> Moments:
    """Mean and centred scatter of one batch ``x`` of shape ``(b, p)``, in float64 (reference).

    Two-pass and obviously correct: ``C_b = (X − x̄_b)ᵀ(X − x̄_b)``. Use it to check the fast
    kernel; it allocates a full float64 copy of the batch.

    Example:
        >>> m = batch_moments(torch.tensor([[1.0, 2.0], [3.0, 6.0]]))
        >>> m.n, m.mean.tolist(), m.scatter.tolist()
        (2, [2.0, 4.0], [[2.0, 4.0], [4.0, 8.0]])
    """
    x = _check_batch(x).to(torch.float64)
    mean = x.mean(dim=0) if x.shape[0] else x.new_zeros(x.shape[1])
    xc = x - mean
    return Moments(int(x.shape[0]), mean, xc.T @ xc)


def merge_moments(a: Moments, b: Moments) -> Moments:
    """Chan merge of two summaries into a new :class:`Moments` (docs/design.md, Streaming moments).

    ``δ = μ_b − μ_a``, ``n = n_a + n_b``, ``μ = μ_a + δ·n_b/n``, ``M = M_a + M_b + δδᵀ·n_a n_b/n``.
    """
    n = a.n + b.n
    if n == 0:
        return Moments(0, a.mean.clone(), a.scatter + b.scatter)
    delta = b.mean - a.mean
    mean = a.mean + delta * (b.n / n)
    scatter = a.scatter + b.scatter + torch.outer(delta, delta) * (a.n * b.n / n)
    return Moments(n, mean, scatter)


def _panel_width(p: int) -> int:
    """About p/10 in multiples of 64, within [192, 512]. Each panel's diagonal block is computed
    whole, ``b·p·w`` wasted FLOPs against ``b·p²`` useful ones, so narrower panels waste less
    while wider GEMMs run faster; the bounds were measured (docs/RESULTS.md, "Measurements
    behind the code's choices")."""
    return min(_PANEL_MAX, max(_PANEL_MIN, (p // 10) // 64 * 64))


def _panels(p: int) -> list[tuple[int, int]]:
    width = _panel_width(p)
    edges = list(range(0, p, width)) + [p]
    if len(edges) > 2 and edges[-1] - edges[-2] < width // 4:
        edges.pop(-2)  # no sliver panel at the end
    return list(zip(edges[:-1], edges[1:], strict=True))


def _upper_rank_update_(scatter: Tensor, z: Tensor) -> None:
    """``triu(scatter) += triu(zᵀz)`` by upper row-panel GEMMs (lower panels left untouched)."""
    for start, stop in _panels(z.shape[1]):
        scatter[start:stop, start:].addmm_(z[:, start:stop].T, z[:, start:])


def _refuse_batch(x: Tensor, n: int, name: str | None, problem: str, *, finite: bool) -> None:
    """Raise the ``ValueError`` of a refused batch, naming it and its first bad row."""
    b = int(x.shape[0])
    label = f"batch {name} ({b} images)" if name else f"batch of {b} images"
    if finite:  # the row holding the largest magnitude
        bad = x.abs().amax(dim=1) >= x.abs().amax()
    else:
        bad = ~torch.isfinite(x).all(dim=1)
    row = int(torch.nonzero(bad)[0, 0]) if bool(bad.any()) else 0
    raise ValueError(
        f"{label}, images {n} to {n + b - 1} of this accumulator, refused: {problem} "
        f"(first in row {row}); the accumulator is unchanged"
    )


def _may_overflow(dtype: torch.dtype) -> bool:
    """Whether values of ``dtype`` can overflow the float64 scatter.

    Entries of a float64 scatter are bounded by its diagonal, sums of squares of centred
    values; a dtype whose largest value squared times 2⁶⁰ images stays far below the float64
    range (float32, float16, bfloat16, every integer type) cannot overflow it.
    """
    return dtype.is_floating_point and torch.finfo(dtype).max > 1e100


def _overflow_bound(x: Tensor) -> float | None:
    """``max |x|`` where the float64 scatter could overflow for this dtype, else ``None``."""
    return float(x.abs().amax()) if _may_overflow(x.dtype) else None


#: The diagonal of the scatter after an update must stay below this (see :func:`chan_update_`).
_SCATTER_LIMIT = 1e300


def _diagonal_bound(old, scale, b: int, n: int):
    """Bound on the scatter's diagonal after folding ``b`` images into ``n``: ``old`` its
    largest entry now, ``scale`` the largest of ``|x|`` and ``|mean|`` (floats or tensors)."""
    return old + 4.0 * (b + min(n, b)) * scale * scale


def _flag_bad_batch_(first_bad: Tensor, x: Tensor, n: int, mean: Tensor, scatter: Tensor) -> None:
    """Deferred refusal: set ``first_bad`` (still −1) to ``n`` if the batch ``x`` is one that
    :func:`chan_update_` refuses, by tensor operations only (no device→host copy)."""
    b = int(x.shape[0])
    if x.dtype.is_floating_point or x.dtype.is_complex:
        bad = ~torch.isfinite(x).all()
    else:
        bad = torch.zeros((), dtype=torch.bool, device=x.device)
    if _may_overflow(x.dtype):
        scale = x.abs().amax().to(device=mean.device, dtype=torch.float64)
        old = torch.zeros((), dtype=torch.float64, device=mean.device)
        if n:
            scale = torch.maximum(scale, mean.abs().amax())
            old = torch.diagonal(scatter).amax()
        bound = _diagonal_bound(old, scale, b, n)
        bad = bad.to(bound.device) | ~(bound < _SCATTER_LIMIT)  # NaN compares False
    first_bad.copy_(torch.where((first_bad < 0) & bad.to(first_bad.device), n, first_bad))


def _refuse_unusable(scatter: Tensor, n: int, mean: Tensor, x: Tensor, name: str | None) -> None:
    """Raise the ``ValueError`` of :func:`chan_update_` for a batch it refuses."""
    _refuse_non_finite(x, n, name)
    largest = _overflow_bound(x)
    if largest is not None:
        b = int(x.shape[0])
        scale = max(largest, float(mean.abs().amax()) if n else 0.0)
        old = float(torch.diagonal(scatter).amax()) if n else 0.0
        if not _diagonal_bound(old, scale, b, n) < _SCATTER_LIMIT:
            problem = f"values up to |x| = {largest:.3g} would overflow the float64 scatter"
            _refuse_batch(x, n, name, problem, finite=True)


def chan_update_(
    scatter: Tensor,
    n: int,
    mean: Tensor,
    x: Tensor,
    *,
    chunk_rows: int = 2048,
    name: str | None = None,
    first_bad: Tensor | None = None,
    shift: Tensor | None = None,
) -> tuple[int, Tensor]:
    """Fold the batch ``x`` ``(b, p)`` into ``(n, mean, scatter)``; ``scatter`` is updated in place.

    ``shift`` (float64 ``(p,)``): the rows are folded in as ``x − shift`` (subtracted in
    float64), so that ``mean`` is the mean about ``shift``; a shift near the data (the
    accumulator's first image) keeps a large common offset out of the rounding of the mean.

    Only the upper triangle (diagonal included) of ``scatter`` is read and written; ``mean`` and
    ``scatter`` are float64 on the same device. The batch is processed in float64 chunks of at most
    ``chunk_rows`` rows, each one Chan update of its own: the chunk is centred on its own mean
    x̄_c, and the cross term √(n·c/(n + c))·(x̄_c − μ) rides along as one extra row of the same
    GEMM. The chunk's mean is summed from its float64 copy (a float32 batch summed with a float64
    accumulator directly is ten times slower on the CPU). A batch of at most
    :data:`SMALL_SCATTER_P` columns is folded on one CPU thread
    (:func:`torchstereo.stats.threads.one_thread`). Returns the new ``(n, mean)``.

    Without ``first_bad``, raises ``ValueError``, before any GEMM and with the state unchanged, if
    ``x`` contains NaN or
    ±inf or values so large that the float64 scatter would overflow (float64 input only: the
    diagonal after the update is bounded by ``max diag + 4·(b + min(n, b))·max(|x|, |mean|)²``,
    which must stay below 1e300). The message names the batch (``name``, its size and its image
    numbers in this accumulator).

    ``first_bad`` (an int64 scalar tensor, −1 while every batch was good) defers that refusal:
    deciding it on the host costs a device→host copy per batch, which stalls a GPU's queue. The
    batch is then folded in whatever it holds, and the first batch that would have been refused
    sets ``first_bad`` to its first image number; the state must not be used once it is ≥ 0
    (:class:`CovarianceAccumulator` checks it whenever its state is read).
    """
    b = int(x.shape[0])
    if b == 0:
        return n, mean
    with one_thread(scatter.device.type == "cpu" and x.shape[1] <= SMALL_SCATTER_P):
        if first_bad is not None:
            _flag_bad_batch_(first_bad, x, n, mean, scatter)
        else:
            _refuse_unusable(scatter, n, mean, x, name)
        return _fold_chunks_(scatter, n, mean, x, chunk_rows=chunk_rows, shift=shift)


#: A scatter up to this side is updated on one CPU thread (:mod:`torchstereo.stats.threads`):
#: its rank updates take at most tens of milliseconds, which a second thread on a shared core
#: slows more than it speeds up (as :data:`torchstereo.stats.hotelling.SMALL_FACTOR_P` for the
#: factorisations).
SMALL_SCATTER_P = 1024


def _fold_chunks_(
    scatter: Tensor, n: int, mean: Tensor, x: Tensor, *, chunk_rows: int, shift: Tensor | None
) -> tuple[int, Tensor]:
    """The Chan updates of :func:`chan_update_`, one per chunk of at most ``chunk_rows`` rows."""
    b, device = int(x.shape[0]), scatter.device
    for first in range(0, b, chunk_rows):
        rows = x[first : first + chunk_rows]
        c = int(rows.shape[0])
        extra = 1 if n > 0 else 0
        z = _chunk_workspace(c + extra, x.shape[1], device)
        centred = z[:c]
        centred.copy_(rows)
        if shift is not None:
            centred.sub_(shift)
        chunk_mean = centred.sum(dim=0).div_(c)
        centred.sub_(chunk_mean)
        total = n + c
        delta = chunk_mean - mean
        if extra:
            torch.mul(delta, math.sqrt(n * c / total), out=z[-1])
        _upper_rank_update_(scatter, z)
        n, mean = total, mean + delta * (c / total)
    return n, mean


#: Per-thread float64 chunk buffers of :func:`chan_update_` on the CPU (see
#: :func:`_chunk_workspace`).
_WORKSPACE = threading.local()

#: Largest chunk buffer kept for reuse, bytes; a larger chunk is allocated afresh.
_WORKSPACE_MAX_BYTES = 1 << 28


def _chunk_workspace(rows: int, p: int, device: torch.device) -> Tensor:
    """A float64 ``(rows, p)`` buffer for one chunk of an update.

    On the CPU each thread keeps one buffer (up to :data:`_WORKSPACE_MAX_BYTES`) and reuses it
    for every chunk of every accumulator: a fresh allocation of the paper's 2049 × 2048 chunk
    (33.6 MB, above glibc's mmap threshold) faults in its pages each time, which cost 5–10% of
    the update. Per thread, so that accumulators updated from different threads never share
    one. Other devices allocate (their caching allocators reuse memory).
    """
    need = rows * p
    if device.type != "cpu" or 8 * need > _WORKSPACE_MAX_BYTES:
        return torch.empty(rows, p, dtype=torch.float64, device=device)
    buffer = getattr(_WORKSPACE, "buffer", None)
    if buffer is None or buffer.numel() < need:
        buffer = torch.empty(need, dtype=torch.float64)
        _WORKSPACE.buffer = buffer
    return buffer[:need].view(rows, p)


def _refuse_non_finite(x: Tensor, n: int, name: str | None) -> None:
    """Refuse ``x`` if it holds NaN or ±inf. The batch's sum in its own dtype carries any of
    them (one fast pass); only a sum that overflowed on finite values is checked element by
    element."""
    if not (x.dtype.is_floating_point or x.dtype.is_complex):
        return
    if bool(torch.isfinite(x.sum(dim=0)).all()) or bool(torch.isfinite(x).all()):
        return
    problem = "it contains NaN or infinite values"
    _refuse_batch(x, n, name, problem, finite=False)


def merge_scatter_(
    scatter_a: Tensor, scatter_b: Tensor, delta: Tensor, weight: float, *, row_offset: int = 0
) -> None:
    """In place ``scatter_a += scatter_b + weight·δ[rows]δᵀ`` for a block of rows.

    ``scatter_a`` and ``scatter_b`` are the rows ``row_offset : row_offset + len`` of p × p
    scatters and ``delta`` is the full ``(p,)`` mean difference. Every element sees the same three
    IEEE operations whatever the row blocking, so a blocked merge (as in
    :meth:`CovarianceAccumulator.sync`) is bitwise equal to a whole-matrix one.
    """
    scatter_a.add_(scatter_b)
    step = max(1, _SYNC_ROWS_FLOATS // delta.numel())  # bounds the outer-product temporary
    for first in range(0, scatter_a.shape[0], step):
        left = delta[row_offset + first : row_offset + first + step] * weight
        scatter_a[first : first + step].add_(left[:, None] * delta[None, :])


def _merge_means(
    n_a: int, mean_a: Tensor, n_b: int, mean_b: Tensor
) -> tuple[int, Tensor, Tensor, float]:
    """``(n, μ, δ, n_a n_b/n)`` of the Chan merge; μ = μ_a when both counts are zero."""
    n = n_a + n_b
    delta = mean_b - mean_a
    if n == 0:
        return 0, mean_a.clone(), delta, 0.0
    return n, mean_a + delta * (n_b / n), delta, n_a * n_b / n


#: Rows that :meth:`CovarianceAccumulator.centred_dot` centres at a time (2 MiB of float64 at
#: p = 2048).
CENTRE_BLOCK_ROWS = 128

#: Side of the blocks :func:`symmetric_from_upper` mirrors at a time (512 KiB of float64).
MIRROR_BLOCK = 256


def symmetric_from_upper(m: Tensor, *, in_place: bool = False) -> Tensor:
    """The symmetric matrix whose upper triangle (diagonal included) is that of ``m``.

    A copy (or ``m`` itself, mirrored ``in_place``), block row by block row: the upper part of
    the row, the transposed upper column below the diagonal block, and the diagonal block by a
    broadcast comparison (not torch.triu, which costs milliseconds even on tiny matrices when
    the cores are oversubscribed). Reading ``m.T`` a block at a time keeps the strided reads in
    the cache (docs/RESULTS.md, "Measurements behind the code's choices"); on the CPU it runs
    on one thread, a pass over memory that a second thread hardly speeds up. In place, each
    block below the diagonal is written from the upper triangle, which no write touches, and
    each diagonal block from a copy of itself.
    """
    p = m.shape[0]
    out = m if in_place else torch.empty_like(m)
    with one_thread(m.device.type == "cpu"):
        for start in range(0, p, MIRROR_BLOCK):
            stop = min(start + MIRROR_BLOCK, p)
            if not in_place:
                out[start:stop, stop:] = m[start:stop, stop:]
            out[start:stop, :start] = m[:start, start:stop].T
            out[start:stop, start:stop] = _diagonal_block(m, start, stop)
    return out


def _diagonal_block(m: Tensor, start: int, stop: int) -> Tensor:
    """The symmetric diagonal block ``[start:stop, start:stop]`` of the matrix whose upper
    triangle is that of ``m`` (a new tensor, by a broadcast comparison)."""
    block = m[start:stop, start:stop]
    index = torch.arange(stop - start, device=m.device)
    return torch.where(index[:, None] <= index[None, :], block, block.T)


def mean_difference(absent: CovarianceAccumulator, present: CovarianceAccumulator) -> Tensor:
    """``Δ̂ = μ_present − μ_absent`` from the moments about each accumulator's shift:
    ``(shift_p − shift_a) + (mean_p − mean_a about their shifts)``, so that a common offset of
    the data (1e12 on a signal of 1) does not round Δ̂ (docs/design.md, Statistics 5)."""
    return present.mean_about(absent._shift.to(present.device)).to(absent.device) - absent._mean


class CovarianceAccumulator:
    """Streaming float64 mean and covariance of flattened images (Eq. 24), exact to merge.

    Args:
        p: length of the data vector (pixels of all views, e.g. 2 × 32 × 32 = 2048).
        max_bytes: memory budget; the constructor raises ``ValueError`` before allocating when
            the state plus one chunk workspace (:meth:`bytes_needed`) exceed it.
        chunk_rows: rows of a batch upcast to float64 at a time (memory/cache trade-off).
        device: where the float64 state lives (default CPU); batches are moved there chunk by chunk.

    Shapes: ``update(x)`` takes ``x`` of shape ``(b, p)`` in any real dtype; ``mean`` is ``(p,)``,
    ``scatter`` and ``covariance`` are ``(p, p)``, all float64.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> acc = CovarianceAccumulator(3)
        >>> for _ in range(4):
        ...     _ = acc.update(128 + torch.randn(250, 3, generator=g))
        >>> acc.n, acc.covariance.shape
        (1000, torch.Size([3, 3]))
    """

    def __init__(
        self,
        p: int,
        *,
        max_bytes: int = DEFAULT_MAX_BYTES,
        chunk_rows: int = 2048,
        device: torch.device | str | None = None,
    ) -> None:
        if isinstance(p, bool) or not isinstance(p, int) or p < 1:
            raise ValueError(f"p must be an integer >= 1; got {p!r}")
        if isinstance(chunk_rows, bool) or not isinstance(chunk_rows, int) or chunk_rows < 1:
            raise ValueError(f"chunk_rows must be an integer >= 1; got {chunk_rows!r}")
        if not isinstance(max_bytes, int) or max_bytes < 1:
            raise ValueError(f"max_bytes must be a positive integer; got {max_bytes!r}")
        needed = self.bytes_needed(p, chunk_rows=chunk_rows)
        if needed > max_bytes:
            raise ValueError(
                f"CovarianceAccumulator(p={p}) needs {needed / 2**20:.1f} MiB "
                f"(8·p·(p + 1) bytes of float64 state plus a {chunk_rows}-row chunk), over "
                f"max_bytes={max_bytes} ({max_bytes / 2**20:.1f} MiB); raise max_bytes or reduce p"
            )
        self.p = p
        self.max_bytes = max_bytes
        self.chunk_rows = chunk_rows
        self.device = torch.device("cpu") if device is None else torch.device(device)
        self._n = 0
        with self._small_on_one_thread():
            self._mean = torch.zeros(p, dtype=torch.float64, device=self.device)  # about _shift
            self._m = torch.zeros(p, p, dtype=torch.float64, device=self.device)  # upper valid
            self._shift = torch.zeros(p, dtype=torch.float64, device=self.device)
        self._first_bad = self._no_bad_batch()

    def _no_bad_batch(self) -> Tensor | None:
        """The deferred check of bad batches (:func:`chan_update_`): off the CPU, a batch is
        refused when the state is next read, not when it arrives, so that an update never
        waits for the device; on the CPU (None) it is refused at once."""
        if self.device.type == "cpu":
            return None
        return torch.full((), -1, dtype=torch.int64, device=self.device)

    def _check_usable(self) -> None:
        """Raise the deferred refusal of a bad batch (one device→host copy), if any."""
        if self._first_bad is None:
            return
        first = int(self._first_bad)
        if first >= 0:
            raise ValueError(
                f"the batch from image {first} of this accumulator (on {self.device}) contained "
                "NaN or infinite values, or values that overflow the float64 scatter; its "
                "moments cannot be used (on this device a batch is checked when the state is "
                "read, not when it arrives)"
            )

    @staticmethod
    def bytes_needed(p: int, *, chunk_rows: int = 2048) -> int:
        """Bytes of float64 state (p² + p) plus one update chunk ((chunk_rows + 1)·p)."""
        return 8 * (p * p + p) + 8 * (chunk_rows + 1) * p

    # --- state -------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of images accumulated."""
        return self._n

    @property
    def mean(self) -> Tensor:
        """Sample mean, float64 ``(p,)``."""
        self._check_usable()
        return self._shift + self._mean

    def centre(self, x: Tensor) -> Tensor:
        """Rows ``x`` ``(k, p)`` less the mean, in float64, as ``(x − shift) − (mean about
        shift)``: a large common offset of the data costs no digits."""
        self._check_usable()
        shift = self._shift.to(x.device)
        return (x.to(torch.float64) - shift) - self._mean.to(x.device)

    def centred_dot(self, x: Tensor, w: Tensor) -> Tensor:
        """``centre(x) @ w`` for rows ``x`` ``(k, p)`` and a vector ``w`` ``(p,)``, float64
        ``(k,)``, centred :data:`CENTRE_BLOCK_ROWS` rows at a time, so that each block stays in
        the cache instead of three passes over a float64 copy of all of ``x``."""
        w = w.to(x.device, torch.float64)
        out = torch.empty(x.shape[0], dtype=torch.float64, device=x.device)
        for start in range(0, x.shape[0], CENTRE_BLOCK_ROWS):
            stop = start + CENTRE_BLOCK_ROWS
            out[start:stop] = self.centre(x[start:stop]) @ w
        return out

    def mean_about(self, origin: Tensor) -> Tensor:
        """``mean − origin`` without forming the mean itself: ``(shift − origin) + (mean about
        shift)``. With ``origin`` near the data the first difference is exact (Sterbenz), so a
        large common offset costs no digits (:func:`mean_difference`)."""
        self._check_usable()
        return (self._shift - origin.to(self.device)) + self._mean

    @property
    def scatter(self) -> Tensor:
        """Centred scatter ``M = Σ (x − x̄)(x − x̄)ᵀ``, float64 ``(p, p)``, exactly symmetric."""
        self._check_usable()
        return symmetric_from_upper(self._m)

    def scatter_plus(self, other: CovarianceAccumulator) -> Tensor:
        """``M + M_other``, float64 ``(p, p)``, exactly symmetric: the upper triangles added,
        then mirrored once (the same values as ``self.scatter + other.scatter``, entry by
        entry, at half the passes over memory)."""
        self._check_usable()
        other._check_usable()
        return symmetric_from_upper(self._m + other._m.to(self.device), in_place=True)

    def scatter_form(self, w: Tensor) -> float:
        """``wᵀ M w`` from the upper triangle the accumulator keeps, without the mirrored copy
        that :attr:`scatter` makes: over block rows b, ``w_bᵀ M_bb w_b + 2·w_bᵀ M_b,>b w_>b``
        (the diagonal blocks mirrored as in :func:`symmetric_from_upper`)."""
        self._check_usable()
        w = torch.as_tensor(w).to(self.device, torch.float64)
        if w.shape != (self.p,):
            raise ValueError(f"w must have shape ({self.p},); got {tuple(w.shape)}")
        total = torch.zeros((), dtype=torch.float64, device=self.device)
        with one_thread(self.device.type == "cpu"):
            for start in range(0, self.p, MIRROR_BLOCK):
                stop = min(start + MIRROR_BLOCK, self.p)
                part = w[start:stop]
                total += part @ (_diagonal_block(self._m, start, stop) @ part)
                if stop < self.p:
                    total += 2.0 * (part @ (self._m[start:stop, stop:] @ w[stop:]))
        return float(total)

    @property
    def covariance(self) -> Tensor:
        """Unbiased sample covariance ``M / (n − 1)`` (Eq. 24), float64 ``(p, p)``."""
        if self._n < 2:
            raise ValueError(f"covariance needs at least 2 images; this accumulator has {self._n}")
        return self.scatter.div_(self._n - 1)

    def update(self, x: Tensor | np.ndarray, *, name: str | None = None) -> CovarianceAccumulator:
        """Add a batch ``x`` of shape ``(b, p)`` (one flattened image per row, a tensor or a
        NumPy array); returns ``self``.

        A batch with NaN, ±inf or values that would overflow the float64 scatter is refused with
        a ``ValueError`` naming it (``name``, e.g. the global image indices) before the state
        changes (:func:`chan_update_`).
        """
        x = _check_batch(x, self.p)
        shift = self._shift
        with self._small_on_one_thread():
            if self._n == 0 and x.shape[0]:
                # the first batch's mean: the moments are kept about it (module docstring,
                # Offsets)
                shift = x[: self.chunk_rows].to(self.device, torch.float64).mean(dim=0)
            self._n, self._mean = chan_update_(
                self._m,
                self._n,
                self._mean,
                x,
                chunk_rows=self.chunk_rows,
                name=name,
                first_bad=self._first_bad,
                shift=shift,
            )
        self._shift = shift
        return self

    def _small_on_one_thread(self):
        """One CPU thread for the state of a small accumulator (:data:`SMALL_SCATTER_P`)."""
        return one_thread(self.device.type == "cpu" and self.p <= SMALL_SCATTER_P)

    def merge(self, other: CovarianceAccumulator) -> CovarianceAccumulator:
        """Fold ``other`` into ``self`` by the exact Chan merge; returns ``self``."""
        if not isinstance(other, CovarianceAccumulator):
            raise ValueError(f"other must be a CovarianceAccumulator; got {type(other).__name__}")
        if other.p != self.p:
            raise ValueError(f"cannot merge accumulators of different p: {self.p} and {other.p}")
        self._check_usable()
        other._check_usable()
        if self._n == 0:
            self._shift = other._shift.to(self.device).clone()
        other_m = other._m.to(self.device)
        n, mean, delta, weight = _merge_means(
            self._n, self._mean, other._n, other.mean_about(self._shift)
        )
        merge_scatter_(self._m, other_m, delta, weight)
        self._n, self._mean = n, mean
        return self

    def clone(self) -> CovarianceAccumulator:
        """An independent copy."""
        out = CovarianceAccumulator(
            self.p, max_bytes=self.max_bytes, chunk_rows=self.chunk_rows, device=self.device
        )
        out._n, out._mean, out._m = self._n, self._mean.clone(), self._m.clone()
        out._shift = self._shift.clone()
        if self._first_bad is not None:
            out._first_bad = self._first_bad.clone()
        return out

    def state_dict(self) -> dict:
        """``{"p", "n", "mean", "scatter", "shift"}`` with the full symmetric scatter (for
        checkpoints); ``mean`` is the mean about ``shift``."""
        self._check_usable()
        return {
            "p": self.p,
            "n": self._n,
            "mean": self._mean.clone(),
            "scatter": symmetric_from_upper(self._m),
            "shift": self._shift.clone(),
        }

    def load_state_dict(self, state: dict) -> CovarianceAccumulator:
        """Restore a :meth:`state_dict` (shapes and values checked; a state without ``shift``
        holds the mean itself); returns ``self``."""
        missing = {"p", "n", "mean", "scatter"} - set(state)
        if missing:
            raise ValueError(f"state is missing keys {sorted(missing)}")
        p, n = int(state["p"]), int(state["n"])
        mean, scatter = torch.as_tensor(state["mean"]), torch.as_tensor(state["scatter"])
        if p != self.p:
            raise ValueError(f"state has p = {p}, this accumulator p = {self.p}")
        if n < 0:
            raise ValueError(f"state has n = {n}; must be >= 0")
        if mean.shape != (p,) or scatter.shape != (p, p):
            raise ValueError(
                f"state mean/scatter must have shapes ({p},) and ({p}, {p}); "
                f"got {tuple(mean.shape)} and {tuple(scatter.shape)}"
            )
        if not (bool(torch.isfinite(mean).all()) and bool(torch.isfinite(scatter).all())):
            raise ValueError("state mean/scatter contain NaN or infinite values")
        self._n = n
        self._mean = mean.to(device=self.device, dtype=torch.float64).clone()
        self._m = scatter.to(device=self.device, dtype=torch.float64).clone()
        shift = torch.as_tensor(state.get("shift", torch.zeros(p, dtype=torch.float64)))
        if shift.shape != (p,) or not bool(torch.isfinite(shift).all()):
            raise ValueError(f"state shift must be a finite ({p},) vector")
        self._shift = shift.to(device=self.device, dtype=torch.float64).clone()
        self._first_bad = self._no_bad_batch()
        return self

    # --- distributed -------------------------------------------------------------------------
    def sync(self, fabric) -> CovarianceAccumulator:
        """Exact merge of this accumulator over all Lightning Fabric ranks, in rank order.

        Collective: every rank must call it. Counts and means are gathered first; the scatter is
        gathered in row blocks (about 2²² float64 values per rank at a time) and merged in rank
        order 0, 1, …, W − 1 with the Chan cross terms, so every rank returns the same new
        accumulator, bitwise equal to ``acc₀.clone().merge(acc₁).merge(acc₂)…`` computed in one
        process. ``self`` is left unchanged. Works with the gloo backend on CPU (the state travels
        on ``fabric.device`` and comes back to ``self.device``).
        """
        world = int(fabric.world_size)
        self._check_usable()
        out = self.clone()
        if world == 1:
            return out
        # On the state's device: NCCL gathers CUDA tensors only.
        counts = torch.tensor([self._n], dtype=torch.int64, device=self.device)
        counts = fabric.all_gather(counts).reshape(world).cpu()
        shifts = fabric.all_gather(self._shift).reshape(world, self.p).to(self.device)
        # every rank's mean about the first non-empty rank's shift
        origin = shifts[int((counts > 0).nonzero()[0])] if bool((counts > 0).any()) else shifts[0]
        means = fabric.all_gather(self._mean).reshape(world, self.p).to(self.device)
        means = (shifts - origin) + means
        ps = torch.tensor([self.p], dtype=torch.int64, device=self.device)
        ps = fabric.all_gather(ps).reshape(world).cpu()
        if bool((ps != self.p).any()):
            raise ValueError(f"ranks hold accumulators of different p: {ps.tolist()}")
        n, mean = int(counts[0]), means[0].clone()
        deltas, weights = [], []
        for rank in range(1, world):
            n, mean, delta, weight = _merge_means(n, mean, int(counts[rank]), means[rank])
            deltas.append(delta)
            weights.append(weight)
        rows = max(1, _SYNC_ROWS_FLOATS // self.p)
        for first in range(0, self.p, rows):
            block = fabric.all_gather(self._m[first : first + rows].contiguous()).to(self.device)
            acc = block[0].clone()
            for rank in range(1, world):
                merge_scatter_(
                    acc, block[rank], deltas[rank - 1], weights[rank - 1], row_offset=first
                )
            out._m[first : first + rows] = acc
        out._n, out._mean, out._shift = n, mean, origin.clone()
        return out

    def __repr__(self) -> str:
        return f"CovarianceAccumulator(p={self.p}, n={self._n}, device={self.device})"

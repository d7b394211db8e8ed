"""Rolland–Barrett lumpy background in 3D (paper section 2.4; docs/design.md, Lumpy)."""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import accumulate

import torch

from torchstereo._validate import as_real, as_size, as_voxels
from torchstereo.devices import to_device
from torchstereo.volumes._grid import centre_bounds, cube_bounds, voxel_centres
from torchstereo.volumes._parallel import parallel_chunks
from torchstereo.volumes.base import Background

__all__ = ["Lumpy"]

#: The paper's lump amplitude, 0.03 on its display scale, in data units (0.03 · 255/32).
PAPER_LUMP_AMPLITUDE = 0.03 * 255 / 32

#: Per-axis lump factors are floored at this value (float32 products stay normal numbers).
FLUSH = 1e-12
_LOG_FLUSH = math.log(FLUSH)

#: z-planes per slab of the block-sparse evaluation (:meth:`Lumpy._evaluate_slabs`).
SLAB = 8
#: Volumes whose slabs are sorted and evaluated together (their results stay in cache).
SLAB_GROUP = 32
#: Volumes whose factor tables and gather indices are formed at once (per thread).
SLAB_BLOCK = 256
#: Slabs per GEMM chunk, taken in order of lump count (each padded to its longest run).
SLAB_CHUNK = 32


def _erf_diff(upper: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
    """``erf(upper) - erf(lower)`` without cancellation when both are far in one tail."""
    both_high = lower > 0
    both_low = upper < 0
    direct = torch.erf(upper) - torch.erf(lower)
    high = torch.erfc(lower) - torch.erfc(upper)
    low = torch.erfc(-upper) - torch.erfc(-lower)
    return torch.where(both_high, high, torch.where(both_low, low, direct))


def _blocks(lo: int, hi: int, size: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` cut into consecutive blocks of at most ``size``."""
    return [(start, min(hi, start + size)) for start in range(lo, hi, size)]


_SCRATCH = threading.local()


class _Scratch:
    """Work buffers of the calling thread, kept between calls on the CPU.

    A fresh large tensor costs a page fault per 4 KiB on first touch, about as much as filling
    it; the buffers of the slab evaluation are therefore kept per thread (on the CPU only) and
    reused, sized by the largest call so far (about 11 MiB per thread for 256 paper volumes).
    """

    def __init__(self, device: torch.device):
        self.device = device
        if device.type == "cpu":
            if not hasattr(_SCRATCH, "buffers"):
                _SCRATCH.buffers = {}
            self.buffers = _SCRATCH.buffers
        else:
            self.buffers = {}

    def get(self, name: str, numel: int) -> torch.Tensor:
        """A float32 buffer of at least ``numel`` elements (contents undefined)."""
        buffer = self.buffers.get(name)
        if buffer is None or buffer.numel() < numel:
            buffer = torch.empty(max(numel, 1), dtype=torch.float32, device=self.device)
            self.buffers[name] = buffer
        return buffer

    def view(self, name: str, shape: tuple[int, ...]) -> torch.Tensor:
        """A contiguous float32 ``shape`` view of the buffer ``name`` (contents undefined)."""
        return self.get(name, math.prod(shape))[: math.prod(shape)].view(shape)


@dataclass(frozen=True)
class _SlabLayout:
    """The slabs of one slab evaluation (:meth:`Lumpy._evaluate_slabs`) and its constants."""

    #: z-planes per slab (``SLAB``, or D when fewer).
    planes: int
    #: slabs per volume.
    count: int
    #: ``count · planes``: the last slab may reach past the cube (those planes are dropped).
    padded_depth: int
    #: GEMM rows per slab: ``(plane, y)``, ``planes · H``.
    rows: int
    #: first and last plane of each slab inside the cube, float64 ``(count,)``.
    first: torch.Tensor
    last: torch.Tensor
    #: the reach ``d`` along z, a hair wider for round-off.
    reach: float
    #: voxel indices along z (padded), y and x, float32.
    grids: list[torch.Tensor]
    #: ``1/(2σ²)`` and the lump amplitude ``a``.
    scale: float
    amplitude: float


@dataclass(frozen=True)
class _SlabChunks:
    """The slabs of a block laid out as GEMM chunks (:func:`_slab_chunks`).

    A slot is one lump of one slab's run, padded to its chunk's longest run with the
    zero-amplitude lump ``n``; a chunk's slots are contiguous.
    """

    #: per slot: the lump (row of the y and x tables; ``n`` for padding), int64.
    lump: torch.Tensor
    #: per slot: the row ``lump · slabs + s`` of the z table (the slab's planes of that lump).
    z_row: torch.Tensor
    #: per chunk: its padded run length K, and where its slots and slabs end.
    widths: list[int]
    slot_cuts: list[int]
    tile_cuts: list[int]
    #: where each group of ``SLAB_GROUP`` volumes' slabs starts (and the total at the end).
    group_cuts: list[int]
    #: slab order ← sorted order, int64 ``(volumes · slabs,)``.
    unsort: torch.Tensor
    #: slabs per group, ``SLAB_GROUP · slabs``.
    per_group: int


def _slab_factor_tables(
    slabs: _SlabLayout, whole: torch.Tensor, fraction: torch.Tensor, scratch: _Scratch
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-axis factors ``exp(-(i - c)²/(2σ²))`` of the ``n`` lumps, and a zero lump (row n).

    Returns ``gz`` ``(n + 1) · slabs × SLAB`` (times ``a``; row ``lump · slabs + s``: the
    planes of slab ``s``), ``gy`` ``(n + 1) × H`` and ``gx`` ``(n + 1) × W``; the zero lump has
    ``gz = 0`` and ``gy = gx = 1``. Floored at ``FLUSH``, as in the dense evaluation (no
    float32 subnormals). In the scratch buffers of the calling thread.
    """
    n = whole.shape[0]
    tables = []
    for axis, grid in enumerate(slabs.grids):
        table = scratch.view(f"table{axis}", (n + 1, grid.numel()))
        diff = torch.sub(grid[None, :], whole[:, axis, None], out=table[:n])
        diff.sub_(fraction[:, axis, None]).square_().mul_(-slabs.scale)
        diff.clamp_min_(_LOG_FLUSH).exp_()
        table[n].fill_(0.0 if axis == 0 else 1.0)
        tables.append(table)
    gz = tables[0].mul_(slabs.amplitude).view(-1, slabs.planes)  # row (lump, slab)
    return gz, tables[1], tables[2]


def _slab_chunks(run_lo: torch.Tensor, run_len: torch.Tensor, n: int, n_slabs: int) -> _SlabChunks:
    """Slabs sorted by (group, run length); chunks of ``SLAB_CHUNK`` within each group.

    ``run_lo``, ``run_len``: each slab's run into the block's ``n`` sorted lumps, slab order
    (volume-major). Sorting by run length within a group of ``SLAB_GROUP`` volumes keeps the
    padding of a chunk to its longest run short; each slab gets ``K`` slots, its run's lumps
    then the zero lump ``n``.
    """
    device = run_len.device
    n_tiles = run_len.numel()
    per_group = SLAB_GROUP * n_slabs
    local = torch.arange(n_tiles, device=device)
    group = torch.div(local, per_group, rounding_mode="floor")
    _, sort = torch.sort(group * (int(run_len.max()) + 1) + run_len)
    length = run_len[sort]
    rank = local - group * per_group  # position within the group once sorted
    chunk = group * -(-per_group // SLAB_CHUNK) + torch.div(rank, SLAB_CHUNK, rounding_mode="floor")
    is_last = torch.ones(n_tiles, dtype=torch.bool, device=device)
    is_last[:-1] = chunk[1:] != chunk[:-1]
    width_of = length[is_last].clamp_min(1)  # per chunk: its longest run
    chunk_sizes = torch.diff(
        torch.nonzero(is_last).squeeze(1), prepend=torch.tensor([-1], device=device)
    )
    slot_run = torch.repeat_interleave(width_of, chunk_sizes)  # padded run per slab
    slot_tile = torch.repeat_interleave(local, slot_run)
    first_slot = slot_run.cumsum(0) - slot_run
    step = torch.arange(slot_tile.numel(), device=device) - first_slot[slot_tile]
    tile = sort[slot_tile]
    lump = torch.where(step < length[slot_tile], run_lo[tile] + step, n)
    z_row = lump * n_slabs + (tile - torch.div(tile, n_slabs, rounding_mode="floor") * n_slabs)
    chunk_first = first_slot[torch.nonzero(is_last).squeeze(1) - chunk_sizes + 1]
    unsort = torch.empty_like(sort)
    unsort[sort] = local
    return _SlabChunks(
        lump=lump,
        z_row=z_row,
        widths=width_of.tolist(),
        slot_cuts=chunk_first.tolist() + [slot_tile.numel()],
        tile_cuts=(torch.nonzero(is_last).squeeze(1) + 1).tolist(),
        group_cuts=list(range(0, n_tiles, per_group)) + [n_tiles],
        unsort=unsort,
        per_group=per_group,
    )


def _multiply_slab_chunks(
    slabs: _SlabLayout,
    chunks: _SlabChunks,
    tables: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    target_rows: torch.Tensor,
    scratch: _Scratch,
) -> None:
    """One batched GEMM ``(SLAB·H × K) @ (K × W)`` per chunk: ``b = Σ (gz ⊗ gy) · gx``.

    The factors of each chunk's slots are gathered from the tables, the ``m`` slabs of the
    chunk multiplied at once, and each group's slabs put back into slab order, straight into
    ``target_rows`` ``(volumes · slabs, SLAB·H·W)``.
    """
    gz, gy, gx = tables
    height, width = slabs.grids[1].numel(), slabs.grids[2].numel()
    n_tiles = chunks.unsort.numel()
    result = scratch.view("result", (min(chunks.per_group, n_tiles), slabs.rows, width))
    cuts, widths = chunks.tile_cuts, chunks.widths
    c, tile_start = 0, 0
    for g0, g1 in zip(chunks.group_cuts[:-1], chunks.group_cuts[1:], strict=True):
        while c < len(widths) and cuts[c] <= g1:
            k, q0, q1 = widths[c], chunks.slot_cuts[c], chunks.slot_cuts[c + 1]
            m, q = cuts[c] - tile_start, q1 - q0
            lump = chunks.lump[q0:q1]
            fz = torch.index_select(
                gz, 0, chunks.z_row[q0:q1], out=scratch.view("fz", (q, slabs.planes))
            )
            fy = torch.index_select(gy, 0, lump, out=scratch.view("fy", (q, height)))
            fx = torch.index_select(gx, 0, lump, out=scratch.view("fx", (q, width)))
            factors = torch.mul(
                fz[:, :, None],
                fy[:, None, :],
                out=scratch.view("factors", (q, slabs.planes, height)),
            )
            torch.bmm(
                factors.view(m, k, slabs.rows).transpose(1, 2),
                fx.view(m, k, width),
                out=result[tile_start - g0 : cuts[c] - g0],
            )
            tile_start = cuts[c]
            c += 1
        # back to slab order, straight into the volumes
        torch.index_select(
            result[: g1 - g0].view(g1 - g0, slabs.rows * width),
            0,
            chunks.unsort[g0:g1] - g0,
            out=target_rows[g0:g1],
        )


class Lumpy(Background):
    """Lumpy background (Rolland & Barrett, JOSA A 9:649, 1992) in a padded cube.

    ``b(r) = Σⱼ a·exp(-|r - cⱼ|²/(2σ²))``: isotropic 3D Gaussian lumps of variance σ² and
    amplitude ``a`` (data units) whose centres cⱼ are continuous, uniform in the cube grown by
    ``padding`` voxels on every side (volume V), then cropped to the central ``(D, H, W)`` cube
    (Zafar, Yesha & Badano 2014, section 2.4: 800 lumps, σ² = 3, a′ = 0.03 on the display
    scale = 0.2390625 data units, padding "12 times the variance of the lump" = 36 voxels per
    side, the default here). A fixed number ``n`` of lumps (the paper) or a Poisson number of
    mean ``n`` (``poisson=True``, Rolland & Barrett's model).

    Moments (docs/design.md, Lumpy), for a padding much wider than σ:
    mean ``μ = (n/V)·a·(2πσ²)^(3/2)``; Poisson
    ``K(r, r′) = (n/V)·a²·(πσ²)^(3/2)·exp(-|r - r′|²/(4σ²))``; fixed count
    ``K_fixed = K - (n/V²)·L(r)·L(r′)`` with ``L(r) = ∫_V l(r - c) dc``.
    :meth:`covariance` evaluates these exactly for the box the lumps are drawn from (the
    integrals are products of erf along each axis), so it also holds for a thin padding; with
    the default padding the cube is stationary and the formulas above hold at every voxel,
    faces and corners included.

    Only the lumps that matter are drawn. A lump's value at a voxel is below ``ε·a``
    (``ε = truncation``) once its centre is farther than the reach ``d = σ·sqrt(2 ln(1/ε))``
    from that voxel along at least one axis. The lumps are drawn only in the relevant box R,
    the box of voxel centres grown by ``d`` (clipped to the padded box): with a fixed total
    their count there is ``Binomial(n, |R|/V)``, with a Poisson total ``Poisson(n·|R|/V)``,
    and they are uniform in R: exactly the law of the lumps of the full model that fall in R.
    Cost grows with the ``n·|R|/V`` lumps that matter (about 85 with the paper's parameters and
    ε = 1e-6), not with the padding.

    Truncation error bound. A lump that is not drawn is worth less than ``ε·|a|`` at every
    voxel. On the CPU a drawn lump is moreover left out of the slabs of z-planes it cannot
    reach (farther than ``d`` along z from all of them, so worth less than ``ε·|a|`` at each
    of their voxels; :meth:`evaluate`). A lump that is evaluated has its per-axis factors
    floored at 1e-12 (keeping float32 out of the slow subnormal range), which moves its value
    by less than ``1e-12·|a|``. So at every voxel each lump is either evaluated (error below
    ``1e-12·|a|``) or not (its whole value, below ``ε·|a|``), and against the same realisation
    evaluated with all its lumps every voxel differs by at most
    ``N_out·ε·|a| + N_in·(ε + 1e-12)·|a| ≤ n·(ε + 1e-12)·|a|`` (``N_out`` lumps outside R,
    ``N_in`` drawn; :meth:`truncation_bound`; ≈ 1.9e-4 with the paper's parameters, against a
    background standard deviation of 0.034), float32 rounding aside. On average, when the
    padding is at least the reach, the lumps not drawn take away
    ``μ - mean(r) ≤ 3·μ·erfc(d/(σ√2))`` (≈ 4.4e-7·μ for ε = 1e-6), and the drawn lumps left
    out of a slab, all farther than ``d`` from the voxel along z, less than
    ``μ·erfc(d/(σ√2))`` more. ``truncation=0`` draws every lump of the padded box and
    evaluates it at every voxel. :meth:`covariance` and :meth:`mean` are exact for the lumps
    as drawn (integrals over R), each evaluated everywhere.

    Evaluation is separable: ``b(z, y, x) = Σⱼ gzⱼ(z)·gyⱼ(y)·gxⱼ(x)`` from per-axis factor
    tables, as batched GEMMs (:meth:`evaluate`): block-sparse on the CPU, one slab of
    ``SLAB`` z-planes at a time with only the lumps within reach of it (about half of them
    with the paper's parameters); dense ``(D × J) @ (J × H·W)`` elsewhere.

    Args:
        size: cube side or ``(D, H, W)``, voxels.
        n_lumps: number of lumps in the padded cube (mean number if ``poisson``); an integer
            for a fixed count.
        lump_variance: σ², voxels² (> 0).
        lump_amplitude: ``a``, data units (the paper's 0.03 display units by default).
        padding: voxels added on every side; ``None`` = ``12 · lump_variance`` (paper).
        poisson: Poisson number of lumps instead of a fixed number.
        truncation: ε in ``[0, 1)``, the relative lump value below which a lump is not drawn.

    Example:
        >>> lumpy = Lumpy(size=16)
        >>> lumpy.padding
        36.0
        >>> lumpy.sample(range(2), seed=0).shape
        torch.Size([2, 16, 16, 16])
    """

    has_analytic_covariance = True

    def __init__(
        self,
        *,
        size: int | Sequence[int] = 32,
        n_lumps: float = 800,
        lump_variance: float = 3.0,
        lump_amplitude: float = PAPER_LUMP_AMPLITUDE,
        padding: float | None = None,
        poisson: bool = False,
        truncation: float = 1e-6,
    ) -> None:
        super().__init__(as_size(size))
        if not isinstance(poisson, bool):
            raise ValueError(f"poisson must be a bool, got {poisson!r}")
        self.poisson = poisson
        self.n_lumps = as_real("n_lumps", n_lumps, nonnegative=True)
        if not poisson:
            if self.n_lumps != int(self.n_lumps):
                raise ValueError(
                    f"n_lumps must be a non-negative integer for a fixed count, got {n_lumps!r} "
                    "(use poisson=True for a mean number)"
                )
            self.n_lumps = int(self.n_lumps)
        self.lump_variance = as_real("lump_variance", lump_variance, positive=True)
        self.lump_amplitude = as_real("lump_amplitude", lump_amplitude)
        if padding is None:
            padding = 12.0 * self.lump_variance
        self.padding = as_real("padding", padding, nonnegative=True)
        self.truncation = as_real("truncation", truncation, nonnegative=True, below=1.0)

        sigma = math.sqrt(self.lump_variance)
        self.reach = (
            math.inf if self.truncation == 0 else sigma * math.sqrt(-2 * math.log(self.truncation))
        )
        self._box = cube_bounds(self.shape, self.padding)  # (3, 2): where centres live
        grown = centre_bounds(self.shape, self.reach)
        region = torch.stack(
            (
                torch.maximum(grown[:, 0], self._box[:, 0]),
                torch.minimum(grown[:, 1], self._box[:, 1]),
            ),
            dim=-1,
        )
        self._region = region  # (3, 2): where the drawn lumps live (R)
        self.box_volume = float((self._box[:, 1] - self._box[:, 0]).prod())
        self.region_fraction = float(
            ((region[:, 1] - region[:, 0]) / (self._box[:, 1] - self._box[:, 0])).prod()
        )
        #: Expected number of lumps drawn per volume.
        self.expected_drawn = self.n_lumps * self.region_fraction
        self._extent = region[:, 1] - region[:, 0]
        self._rate = torch.tensor([self.expected_drawn], dtype=torch.float64)
        self._trials = torch.tensor([float(self.n_lumps)], dtype=torch.float64)
        self._prob = torch.tensor([self.region_fraction], dtype=torch.float64)

    # ------------------------------------------------------------------ sampling

    def draw_centres(self, generator: torch.Generator) -> torch.Tensor:
        """The lumps of one volume that can reach it: float64 ``(J, 3)`` centres ``(z, y, x)``.

        Draw order (fixed, so a volume depends on its generator only): the count, then the
        ``J × 3`` uniforms.
        """
        return self._draw_unit(generator).mul_(self._extent).add_(self._region[:, 0])

    def _draw_unit(self, generator: torch.Generator) -> torch.Tensor:
        """The random numbers of :meth:`draw_centres`: ``(J, 3)`` uniforms in [0, 1)."""
        if self.region_fraction >= 1.0 and not self.poisson:
            count = self.n_lumps
        elif self.poisson:
            count = int(torch.poisson(self._rate, generator=generator).item())
        else:
            count = int(torch.binomial(self._trials, self._prob, generator=generator).item())
        return torch.rand((count, 3), generator=generator, dtype=torch.float64)

    def _sample(self, generators: list[torch.Generator], out: torch.Tensor) -> torch.Tensor:
        # Drawn serially: the draws are Python-bound, and threads would contend for the GIL.
        units = [self._draw_unit(generator) for generator in generators]
        counts = [unit.shape[0] for unit in units]
        # the same float64 arithmetic as draw_centres, for all volumes at once
        flat = torch.cat(units).mul_(self._extent).add_(self._region[:, 0])
        if self._slabs_pay(out.device):  # as evaluate(method="auto")
            return self._evaluate_slabs(flat, counts, out)
        return self._evaluate_dense(list(flat.split(counts)), out)

    def evaluate(
        self,
        centres: list[torch.Tensor],
        *,
        device=None,
        out: torch.Tensor | None = None,
        method: str = "auto",
    ) -> torch.Tensor:
        """Volumes from lump centres (one ``(Jᵦ, 3)`` tensor per volume): float32 ``(B, D, H, W)``.

        Args:
            centres: lump centres ``(Jᵦ, 3)`` in ``(z, y, x)`` world coordinates, per volume.
            device: where the volumes are made when ``out`` is not given.
            out: optional contiguous float32 ``(B, D, H, W)`` tensor to write into and return.
            method: ``"slabs"`` (block-sparse, :meth:`_evaluate_slabs`: a slab of ``SLAB``
                z-planes gets only the lumps within the reach of it), ``"dense"`` (every lump
                at every voxel, :meth:`_evaluate_dense`, the reference) or ``"auto"``: slabs on
                the CPU when they can leave lumps out (``truncation > 0``), else dense (CUDA
                included: the dense GEMMs suit a GPU; the slab path is not tuned there).

        The two methods differ by float32 summation order and by the lumps a slab leaves out,
        each worth less than ``ε·|a|`` at the voxels concerned (:meth:`truncation_bound`).
        """
        if method not in ("auto", "slabs", "dense"):
            raise ValueError(f"method must be 'auto', 'slabs' or 'dense', got {method!r}")
        depth, height, width = self.shape
        if out is None:
            device = torch.device("cpu") if device is None else torch.device(device)
            out = torch.empty(
                (len(centres), depth, height, width), dtype=torch.float32, device=device
            )
        if method == "auto":
            method = "slabs" if self._slabs_pay(out.device) else "dense"
        if method == "slabs":
            counts = [c.shape[0] for c in centres]
            flat = torch.cat(centres) if centres else torch.zeros((0, 3), dtype=torch.float64)
            return self._evaluate_slabs(flat, counts, out)
        return self._evaluate_dense(centres, out)

    def _slabs_pay(self, device: torch.device) -> bool:
        """Whether ``method="auto"`` takes the slab evaluation: on the CPU, with ``ε > 0``."""
        return device.type == "cpu" and self.truncation > 0

    def _split_centres(self, centres: torch.Tensor, device) -> tuple[torch.Tensor, torch.Tensor]:
        """Centres in voxel-index units split into float32 integer and fractional parts.

        The differences ``(i - k) - f`` are then formed in float32 without losing the sub-voxel
        position of a lump far from the origin.
        """
        index_units = centres.to(torch.float64) + (
            torch.tensor(self.shape, dtype=torch.float64, device=centres.device) / 2 - 0.5
        )
        whole = index_units.floor()
        fraction = to_device(index_units - whole, device, torch.float32)
        return to_device(whole, device, torch.float32), fraction

    def _evaluate_dense(self, centres: list[torch.Tensor], out: torch.Tensor) -> torch.Tensor:
        """Every drawn lump at every voxel: one GEMM ``(D × J) @ (J × H·W)`` per volume group.

        Per-axis factor tables, then one batched GEMM per group of consecutive volumes (lumps
        padded to the group's largest count with zero amplitude; groups sized to keep the
        ``(group, J, H·W)`` factor table in cache). On the CPU the volumes are split between
        threads (:mod:`torchstereo.volumes._parallel`). Device-agnostic (the CUDA path).
        """
        depth, height, width = self.shape
        batch = len(centres)
        device = out.device
        counts = [c.shape[0] for c in centres]
        j_max = max(counts, default=0)
        if j_max == 0:
            return out.zero_()
        # the drawn centres are split on the host and copied once (small, and not waited for)
        padded = torch.nn.utils.rnn.pad_sequence(
            [c.to(torch.float64) for c in centres], batch_first=True
        )
        present = torch.arange(j_max)[None, :] < torch.tensor(counts)[:, None]
        amplitude = to_device(present * self.lump_amplitude, device, torch.float32)
        whole, fraction = self._split_centres(padded, device)
        grids = [torch.arange(n, dtype=torch.float32, device=device) for n in self.shape]
        scale = 1.0 / (2.0 * self.lump_variance)
        budget = (2 << 20) if device.type == "cpu" else (1 << 30)
        group = max(1, budget // (j_max * height * width * 4))
        flat_out = out.view(batch, depth, height * width)

        def table(lo: int, hi: int, axis: int) -> torch.Tensor:
            """``exp(-(i - c)²/(2σ²))`` for the lumps of volumes [lo, hi): ``(n, J, n_axis)``."""
            diff = grids[axis][None, None, :] - whole[lo:hi, :, axis, None]
            diff -= fraction[lo:hi, :, axis, None]
            # Floored at FLUSH: neither exp nor the products of three factors then meet
            # float32 subnormals, whose arithmetic is an order of magnitude slower.
            return diff.square_().mul_(-scale).clamp_min_(_LOG_FLUSH).exp_()

        def run(lo: int, hi: int) -> None:
            gz = table(lo, hi, 0).mul_(amplitude[lo:hi, :, None]).transpose(1, 2)  # (n, D, J)
            gy, gx = table(lo, hi, 1), table(lo, hi, 2)  # (n, J, H), (n, J, W)
            # Scratch reused by every group of this worker: a fresh large tensor per group
            # would cost a page fault per 4 KiB, as much as forming the factor table.
            scratch = torch.empty(group * j_max * height * width, device=device)
            for start in range(0, hi - lo, group):
                stop = min(hi - lo, start + group)
                g, jc = stop - start, max(counts[lo + start : lo + stop])
                target = flat_out[lo + start : lo + stop]
                if jc == 0:
                    target.zero_()
                    continue
                factors = scratch[: g * jc * height * width].view(g, jc, height, width)
                torch.mul(gy[start:stop, :jc, :, None], gx[start:stop, :jc, None, :], out=factors)
                torch.bmm(gz[start:stop, :, :jc], factors.view(g, jc, -1), out=target)

        if device.type == "cpu":
            parallel_chunks(run, batch, min_per_worker=group)
        else:
            run(0, batch)
        return out

    def _evaluate_slabs(
        self, flat: torch.Tensor, counts: list[int], out: torch.Tensor
    ) -> torch.Tensor:
        """Block-sparse evaluation: each slab of ``SLAB`` z-planes gets only the lumps near it.

        A lump enters the slab of planes ``[k₀, k₁]`` when its centre is within the reach
        ``d`` of them along z, ``k₀ - d ≤ c_z ≤ k₁ + d`` (index units; a hair wider for
        round-off); a lump left out is farther than ``d`` along z from every voxel of the slab
        and worth less than ``ε·|a|`` there (class docstring, truncation bound). With the lumps
        of every volume sorted by ``c_z``, a slab's lumps are a contiguous run ``[lo, hi)``.
        The slabs of ``SLAB_GROUP`` consecutive volumes are sorted by run length and cut into
        chunks of ``SLAB_CHUNK``; each chunk is one batched GEMM ``(SLAB·H × K) @ (K × W)``,
        ``K`` the chunk's longest run (shorter runs padded with a zero-amplitude lump), of the
        gathered factors ``gz ⊗ gy`` and ``gx``; the group's slabs then go back into place.
        With the paper's parameters a slab of 8 planes meets ~43.5 of the ~85 lumps: ~0.51 of
        the dense FLOPs, in GEMMs large enough to run near the dense rate ((z, y) tiles would
        need fewer FLOPs but ran no faster here: small GEMMs, more gathering). Exact for the lumps
        it evaluates (per-axis factors floored at ``FLUSH`` as in :meth:`_evaluate_dense`), so
        the two differ by float32 summation order and the omitted lumps only. CPU threads as
        in the dense evaluation.

        Steps, per block of ``SLAB_BLOCK`` volumes (:meth:`_evaluate_slab_block`): the lumps
        sorted along z and each slab's run (:meth:`_slab_runs`), the per-axis factor tables
        (:func:`_slab_factor_tables`), the slabs laid out in chunks (:func:`_slab_chunks`) and
        one GEMM per chunk (:func:`_multiply_slab_chunks`).
        """
        depth, height, width = self.shape
        batch = len(counts)
        device = out.device
        if sum(counts) == 0:
            return out.zero_()
        slabs = self._slab_layout(device)
        flat = to_device(flat, device, torch.float64)
        offsets = [0]
        for c in counts:
            offsets.append(offsets[-1] + c)
        ragged = slabs.padded_depth != depth
        target = (
            torch.empty((batch, slabs.padded_depth, height, width), device=device)
            if ragged
            else out
        )
        target_rows = target.view(batch * slabs.count, slabs.rows * width)

        def run(lo: int, hi: int) -> None:
            scratch = _Scratch(device)
            for v0, v1 in _blocks(lo, hi, SLAB_BLOCK):
                rows = target_rows[v0 * slabs.count : v1 * slabs.count]
                if offsets[v1] > offsets[v0]:
                    centres = flat[offsets[v0] : offsets[v1]]
                    self._evaluate_slab_block(slabs, centres, counts[v0:v1], rows, scratch)
                else:
                    rows.zero_()

        if device.type == "cpu":
            parallel_chunks(run, batch, min_per_worker=SLAB_GROUP)
        else:
            run(0, batch)
        if ragged:
            out.copy_(target[:, :depth])
        return out

    def _slab_layout(self, device: torch.device) -> _SlabLayout:
        """The slabs of ``SLAB`` z-planes that cover the cube, and what every block shares."""
        depth, height, width = self.shape
        slab = min(SLAB, depth)
        count = -(-depth // slab)
        padded_depth = count * slab
        first = torch.arange(count, dtype=torch.float64, device=device) * slab
        return _SlabLayout(
            planes=slab,
            count=count,
            padded_depth=padded_depth,
            rows=slab * height,
            first=first,
            last=(first + slab - 1).clamp_max(depth - 1),
            reach=self.reach * (1 + 1e-9) + 1e-6,
            grids=[
                torch.arange(n, dtype=torch.float32, device=device)
                for n in (padded_depth, height, width)
            ],
            scale=1.0 / (2.0 * self.lump_variance),
            amplitude=float(self.lump_amplitude),
        )

    def _evaluate_slab_block(
        self,
        slabs: _SlabLayout,
        centres: torch.Tensor,
        counts: list[int],
        target_rows: torch.Tensor,
        scratch: _Scratch,
    ) -> None:
        """One block of volumes: lumps sorted, factor tables, slots of every chunk, GEMMs.

        ``centres``: the block's lumps ``(n, 3)`` float64, volume after volume (``counts``);
        ``target_rows``: its slabs ``(volumes · slabs, SLAB·H·W)``, written in place.
        """
        whole, fraction, run_lo, run_len = self._slab_runs(slabs, centres, counts)
        tables = _slab_factor_tables(slabs, whole, fraction, scratch)
        chunks = _slab_chunks(run_lo, run_len, centres.shape[0], slabs.count)
        _multiply_slab_chunks(slabs, chunks, tables, target_rows, scratch)

    def _slab_runs(
        self, slabs: _SlabLayout, centres: torch.Tensor, counts: list[int]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The block's lumps sorted by ``c_z`` within each volume, and the run of each slab.

        Each volume's lumps are sorted by ``c_z`` (index units) in a ``(volumes, J_max)``
        table padded with inf; the run of slab ``(b, s)`` is then the lumps within reach of its
        planes ``[k₀, k₁]`` along z: a start and a length into the sorted lumps.

        Returns:
            ``whole``, ``fraction``: the sorted centres split as :meth:`_split_centres` does,
            float32 ``(n, 3)``; ``run_lo``, ``run_len``: int64 ``(volumes · slabs,)``.
        """
        device = centres.device
        n, nv = centres.shape[0], len(counts)
        count = torch.tensor(counts, dtype=torch.int64, device=device)
        start = torch.tensor(
            list(accumulate(counts[:-1], initial=0)), dtype=torch.int64, device=device
        )
        volume = torch.repeat_interleave(torch.arange(nv, device=device), count)
        uz = torch.full((nv, max(counts)), math.inf, dtype=torch.float64, device=device)
        uz[volume, torch.arange(n, device=device) - start[volume]] = centres[:, 0] + (
            self.shape[0] / 2 - 0.5
        )
        uz, rank = torch.sort(uz, dim=1)
        order = (rank + start[:, None])[rank < count[:, None]]
        whole, fraction = self._split_centres(centres[order], device)
        run_lo = torch.searchsorted(
            uz, (slabs.first - slabs.reach).expand(nv, slabs.count).contiguous()
        )
        run_hi = torch.searchsorted(
            uz, (slabs.last + slabs.reach).expand(nv, slabs.count).contiguous(), right=True
        )
        run_len = (run_hi.minimum(count[:, None]) - run_lo).view(-1)
        run_lo = (run_lo + start[:, None]).view(-1)  # into this block's sorted lumps
        return whole, fraction, run_lo, run_len

    # ------------------------------------------------------------------ moments

    def mean_value(self) -> float:
        """``μ = (n/V)·a·(2πσ²)^(3/2)`` (docs/design.md, Lumpy): every voxel's mean, full model."""
        return (
            self.n_lumps
            / self.box_volume
            * self.lump_amplitude
            * (2 * math.pi * self.lump_variance) ** 1.5
        )

    def _lump_integral(self, points: torch.Tensor) -> torch.Tensor:
        """``L(r) = ∫_R l(r - c) dc`` over the drawn box R, in closed form: ``(n,)``."""
        sigma = math.sqrt(self.lump_variance)
        lo, hi = self._region[:, 0], self._region[:, 1]
        s2 = sigma * math.sqrt(2.0)
        per_axis = (
            sigma * math.sqrt(math.pi / 2) * _erf_diff((hi - points) / s2, (lo - points) / s2)
        )
        return self.lump_amplitude * per_axis.prod(-1)

    def mean(self, voxels) -> torch.Tensor:
        """Exact ensemble mean of the drawn lumps at flat ``voxels``: float64 ``(n,)``.

        ``(n/V)·L(r)``; within ``3·μ·erfc(d/(σ√2))`` of :meth:`mean_value` when the padding is
        at least the reach. The slab evaluation of :meth:`sample` on the CPU leaves out drawn
        lumps farther than ``d`` along z, less than ``μ·erfc(d/(σ√2))`` more on average
        (class docstring; ≈ 1.5e-7·μ for ε = 1e-6).
        """
        points = voxel_centres(as_voxels(voxels, self.shape), self.shape)
        return self.n_lumps / self.box_volume * self._lump_integral(points)

    def _covariance(self, voxels: torch.Tensor) -> torch.Tensor:
        points = voxel_centres(voxels, self.shape)  # (n, 3)
        sigma = math.sqrt(self.lump_variance)
        lo, hi = self._region[:, 0], self._region[:, 1]
        density = self.n_lumps / self.box_volume
        # ∫_R l(r - c) l(r′ - c) dc
        #   = a² exp(-|r - r′|²/(4σ²)) Π_k (σ√π/2)[erf((hi - m)/σ) - erf((lo - m)/σ)]
        diff2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
        mid = (points[:, None, :] + points[None, :, :]) / 2
        overlap = (
            sigma * math.sqrt(math.pi) / 2 * _erf_diff((hi - mid) / sigma, (lo - mid) / sigma)
        ).prod(-1)
        cov = (
            density
            * self.lump_amplitude**2
            * torch.exp(-diff2 / (4 * self.lump_variance))
            * overlap
        )
        if not self.poisson:
            integral = self._lump_integral(points)
            cov = cov - self.n_lumps / self.box_volume**2 * integral[:, None] * integral[None, :]
        return cov

    def covariance_bytes(self, n_voxels: int) -> int:
        """Peak bytes of :meth:`covariance`: the pairwise offsets, midpoints and erf factors
        (three float64 values per pair each) beside the result, about ten n² float64."""
        return 10 * 8 * n_voxels * n_voxels

    def truncation_bound(self, n_outside: float | None = None, n_inside: float = 0) -> float:
        """Largest possible |full - sampled| at any voxel: ``(N_out·ε + N_in·(ε + FLUSH))·|a|``.

        ``N_out`` lumps not drawn (default ``n_lumps``), ``N_in`` drawn: a drawn lump is either
        evaluated at a voxel (error below ``FLUSH·|a|``) or, in a slab it cannot reach, left
        out there (below ``ε·|a|``; class docstring). Float32 rounding comes on top.
        """
        n_outside = self.n_lumps if n_outside is None else n_outside
        return (
            float(n_outside) * self.truncation + float(n_inside) * (self.truncation + FLUSH)
        ) * abs(self.lump_amplitude)

    def _config(self) -> dict:
        return {
            "size": self.shape,
            "n_lumps": self.n_lumps,
            "lump_variance": self.lump_variance,
            "lump_amplitude": self.lump_amplitude,
            "padding": self.padding,
            "poisson": self.poisson,
            "truncation": self.truncation,
        }

"""Rolland–Barrett lumpy background in 3D (paper section 2.4; DESIGN "Backgrounds")."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from torchstereo.volumes._checks import as_real, as_size, as_voxels
from torchstereo.volumes._grid import axis_centres, centre_bounds, cube_bounds, voxel_centres
from torchstereo.volumes._parallel import parallel_chunks
from torchstereo.volumes.base import Background

__all__ = ["Lumpy", "lumps_reference"]

#: The paper's lump amplitude, 0.03 on its display scale, in data units (0.03 · 255/32).
PAPER_LUMP_AMPLITUDE = 0.03 * 255 / 32

#: Per-axis lump factors are floored at this value (float32 products stay normal numbers).
FLUSH = 1e-12
_LOG_FLUSH = math.log(FLUSH)


def _erf_diff(upper: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
    """``erf(upper) - erf(lower)`` without cancellation when both are far in one tail."""
    both_high = lower > 0
    both_low = upper < 0
    direct = torch.erf(upper) - torch.erf(lower)
    high = torch.erfc(lower) - torch.erfc(upper)
    low = torch.erfc(-upper) - torch.erfc(-lower)
    return torch.where(both_high, high, torch.where(both_low, low, direct))


def lumps_reference(
    centres: torch.Tensor, shape: tuple[int, int, int], *, variance: float, amplitude: float
) -> torch.Tensor:
    """Slow, obviously-correct lump sum: ``b(r) = Σⱼ a·exp(-|r - cⱼ|²/(2σ²))`` in float64.

    Args:
        centres: lump centres ``(J, 3)`` in ``(z, y, x)`` world coordinates.
        shape: ``(D, H, W)``.

    Returns:
        float64 ``(D, H, W)``: every lump evaluated at every voxel centre, no truncation.
    """
    depth, height, width = shape
    grid = torch.stack(
        torch.meshgrid(
            axis_centres(depth), axis_centres(height), axis_centres(width), indexing="ij"
        ),
        dim=-1,
    ).reshape(-1, 3)
    total = torch.zeros(grid.shape[0], dtype=torch.float64)
    for chunk in centres.to(torch.float64).split(256):
        distance2 = ((grid[:, None, :] - chunk[None, :, :]) ** 2).sum(-1)
        total += torch.exp(-distance2 / (2 * variance)).sum(-1)
    return (amplitude * total).reshape(shape)


class Lumpy(Background):
    """Lumpy background (Rolland & Barrett, JOSA A 9:649, 1992) in a padded cube.

    ``b(r) = Σⱼ a·exp(-|r - cⱼ|²/(2σ²))``: isotropic 3D Gaussian lumps of variance σ² and
    amplitude ``a`` (data units) whose centres cⱼ are continuous, uniform in the cube grown by
    ``padding`` voxels on every side (volume V), then cropped to the central ``(D, H, W)`` cube
    (Zafar, Yesha & Badano 2014, section 2.4: 800 lumps, σ² = 3, a′ = 0.03 on the display
    scale = 0.2390625 data units, padding "12 times the variance of the lump" = 36 voxels per
    side, the default here). A fixed number ``n`` of lumps (the paper) or a Poisson number of
    mean ``n`` (``poisson=True``, Rolland & Barrett's model).

    Moments (DESIGN), for a padding much wider than σ:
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
    voxel, and per-axis factors are floored at 1e-12 (keeping float32 out of the slow
    subnormal range), which moves a drawn lump's value by less than ``1e-12·|a|``. So against
    the same realisation evaluated with all its lumps, every voxel differs by at most
    ``N_out·ε·|a| + N_in·1e-12·|a| ≤ n·(ε + 1e-12)·|a|`` (``N_out`` lumps outside R, ``N_in``
    drawn; ≈ 1.9e-4 with the paper's parameters, against a background standard deviation of
    0.034). On average, when the padding is at least the reach, the lumps not drawn take
    away ``μ - mean(r) ≤ 3·μ·erfc(d/(σ√2))`` (≈ 4.4e-7·μ for ε = 1e-6). ``truncation=0``
    draws every lump of the padded box. :meth:`covariance` and :meth:`mean` are exact for the
    lumps as drawn (integrals over R).

    Evaluation is separable: ``b(z, y, x) = Σⱼ gzⱼ(z)·gyⱼ(y)·gxⱼ(x)``, a batched GEMM
    ``(D × J) @ (J × H·W)`` after forming per-axis factor tables (:meth:`evaluate`).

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
        if self.region_fraction >= 1.0 and not self.poisson:
            count = self.n_lumps
        elif self.poisson:
            count = int(torch.poisson(self._rate, generator=generator).item())
        else:
            count = int(torch.binomial(self._trials, self._prob, generator=generator).item())
        unit = torch.rand((count, 3), generator=generator, dtype=torch.float64)
        return unit.mul_(self._extent).add_(self._region[:, 0])

    def _sample(self, generators: list[torch.Generator], out: torch.Tensor) -> torch.Tensor:
        def draw(lo: int, hi: int) -> list[torch.Tensor]:
            return [self.draw_centres(generators[b]) for b in range(lo, hi)]

        centres = [c for chunk in parallel_chunks(draw, len(generators)) for c in chunk]
        return self.evaluate(centres, out=out)

    def evaluate(
        self, centres: list[torch.Tensor], *, device=None, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Volumes from lump centres (one ``(Jᵦ, 3)`` tensor per volume): float32 ``(B, D, H, W)``.

        Per-axis factor tables, then one GEMM ``(D × J) @ (J × H·W)`` per group of consecutive
        volumes (lumps padded to the group's largest count with zero amplitude; groups sized
        to keep the ``(group, J, H·W)`` factor table in cache). On the CPU the volumes are
        split between threads (:mod:`torchstereo.volumes._parallel`).
        """
        depth, height, width = self.shape
        batch = len(centres)
        if out is None:
            device = torch.device("cpu") if device is None else torch.device(device)
            out = torch.empty((batch, depth, height, width), dtype=torch.float32, device=device)
        device = out.device
        counts = [c.shape[0] for c in centres]
        j_max = max(counts, default=0)
        if j_max == 0:
            return out.zero_()
        padded = torch.nn.utils.rnn.pad_sequence(
            [c.to(torch.float64) for c in centres], batch_first=True
        ).to(device)
        present = torch.arange(j_max)[None, :] < torch.tensor(counts)[:, None]
        amplitude = (present * self.lump_amplitude).to(device=device, dtype=torch.float32)
        # Centres in voxel-index units split into integer and fractional parts, so that the
        # differences (i - k) - f are formed in float32 without losing the sub-voxel position.
        index_units = padded + (torch.tensor(self.shape, dtype=torch.float64) / 2 - 0.5).to(device)
        whole = index_units.floor()
        fraction = (index_units - whole).to(torch.float32)
        whole = whole.to(torch.float32)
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

    # ------------------------------------------------------------------ moments

    def mean_value(self) -> float:
        """``μ = (n/V)·a·(2πσ²)^(3/2)`` (DESIGN): the mean of every voxel for the full model."""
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
        """Exact ensemble mean of the sampled volumes at flat ``voxels``: float64 ``(n,)``.

        ``(n/V)·L(r)``; within ``3·μ·erfc(d/(σ√2))`` of :meth:`mean_value` when the padding is
        at least the reach (class docstring).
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

    def truncation_bound(self, n_outside: float | None = None, n_inside: float = 0) -> float:
        """Largest possible |full - sampled| at any voxel: ``(N_out·ε + N_in·FLUSH)·|a|``.

        ``N_out`` lumps not drawn (default ``n_lumps``), ``N_in`` drawn.
        """
        n_outside = self.n_lumps if n_outside is None else n_outside
        return (float(n_outside) * self.truncation + float(n_inside) * FLUSH) * abs(
            self.lump_amplitude
        )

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

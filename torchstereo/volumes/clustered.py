"""Clustered lumpy background (Bochud, Abbey & Eckstein 1999) extended to 3D."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.special
import torch

from torchstereo._validate import as_real, as_size, as_voxels
from torchstereo.devices import to_device
from torchstereo.volumes._grid import axis_centres, cube_bounds, voxel_centres
from torchstereo.volumes._parallel import parallel_chunks
from torchstereo.volumes.base import Background

__all__ = ["ClusteredLumpy", "blob_sum_at", "blobs_reference", "random_rotations"]


def random_rotations(count: int, generator: torch.Generator) -> torch.Tensor:
    """``count`` rotation matrices uniform on SO(3) (Haar), float64 ``(count, 3, 3)``.

    A normalised 4D Gaussian is uniform on the unit quaternions (Shoemake, Graphics Gems III,
    1992); the quaternion's rotation matrix is then Haar-distributed.
    """
    q = torch.randn((count, 4), generator=generator, dtype=torch.float64)
    w, x, y, z = (q / q.norm(dim=1, keepdim=True)).unbind(1)
    return torch.stack(
        (
            torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)), -1),
            torch.stack((2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)), -1),
            torch.stack((2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)), -1),
        ),
        dim=1,
    )


def blobs_reference(
    positions: torch.Tensor,
    rotations: torch.Tensor,
    shape: tuple[int, int, int],
    *,
    lengths: tuple[float, float, float],
    alpha: float,
    beta: float,
    amplitude: float = 1.0,
) -> torch.Tensor:
    """Slow, direct blob sum in float64 (Bochud et al.'s formula, read literally in 3D).

    ``b(r) = a·Σ exp(-α·|d|^β / L(Rᵀ d/|d|))``, ``d = r - p``, with the ellipsoid radius
    ``L(u) = 1/sqrt(u₀²/L₀² + u₁²/L₁² + u₂²/L₂²)`` in the blob's frame (columns of R).

    Args:
        positions: blob centres ``(N, 3)``, world ``(z, y, x)``.
        rotations: each blob's cluster rotation ``(N, 3, 3)``.

    Returns:
        float64 ``(D, H, W)``.
    """
    depth, height, width = shape
    grid = torch.stack(
        torch.meshgrid(
            axis_centres(depth), axis_centres(height), axis_centres(width), indexing="ij"
        ),
        dim=-1,
    ).reshape(-1, 3)
    total = blob_sum_at(grid, positions, rotations, lengths=lengths, alpha=alpha, beta=beta)
    return (amplitude * total).reshape(shape)


def blob_sum_at(
    points: torch.Tensor,
    positions: torch.Tensor,
    rotations: torch.Tensor,
    *,
    lengths: tuple[float, float, float],
    alpha: float,
    beta: float,
) -> torch.Tensor:
    """The unit-amplitude sum of :func:`blobs_reference` at any ``points`` ``(M, 3)`` (world
    ``(z, y, x)``), directly in float64: ``(M,)``."""
    points = points.to(torch.float64)
    inv_len2 = 1.0 / torch.tensor(lengths, dtype=torch.float64) ** 2
    total = torch.zeros(points.shape[0], dtype=torch.float64)
    chunk = max(1, (1 << 18) // max(1, points.shape[0]))  # blobs at a time
    for p, rot in zip(
        positions.to(torch.float64).split(chunk), rotations.to(torch.float64).split(chunk)
    ):
        d = points[None, :, :] - p[:, None, :]  # (blobs, points, 3)
        dist = d.norm(dim=-1)
        u = (d / dist.clamp_min(1e-300)[..., None]) @ rot  # direction in the blob frame
        radius = 1.0 / torch.sqrt((u**2 * inv_len2).sum(-1))
        value = torch.exp(-alpha * dist**beta / radius)
        total += torch.where(dist > 0, value, torch.ones_like(value)).sum(0)
    return total


def _sphere_nodes(n_mu: int = 96, n_phi: int = 192) -> tuple[np.ndarray, np.ndarray]:
    """Product quadrature on the unit sphere: unit vectors ``(n, 3)`` and weights summing to 4π."""
    mu, w_mu = np.polynomial.legendre.leggauss(n_mu)
    phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    s = np.sqrt(1 - mu**2)
    u = np.stack(
        (
            np.repeat(mu, n_phi),
            np.outer(s, np.cos(phi)).ravel(),
            np.outer(s, np.sin(phi)).ravel(),
        ),
        axis=1,
    )
    return u, np.repeat(w_mu, n_phi) * (2 * np.pi / n_phi)


class ClusteredLumpy(Background):
    """Clustered lumpy background (Bochud, Abbey & Eckstein, Opt. Express 4:33, 1999) in 3D.

    ``b(r) = a·Σₖ Σₙ l(r - cₖ - oₖₙ; Rₖ)``: cluster centres cₖ uniform in the cube grown by
    ``padding`` voxels per side, Poisson in number (``k_bar`` clusters per cube volume on
    average, i.e. ``k_bar · V_pad/V`` in the padded box); cluster k has a Poisson(``n_bar``)
    number of blobs at Gaussian offsets ``oₖₙ ~ N(0, sigma² I)``, and one random orientation
    Rₖ (uniform on SO(3), the 3D counterpart of Bochud's one uniform angle θ per cluster).
    The blob is Bochud's ``l(r) = exp(-α·|r|^β / L(φ - θ))`` with the ellipse radius
    ``L(ψ) = Lx·Ly / sqrt(Ly² cos²ψ + Lx² sin²ψ)`` replaced by the radius of the ellipsoid with
    semi-axes ``(lx, ly, lz)`` along the cluster's axes in the direction of r:
    ``L(u) = 1 / sqrt(u_x²/lx² + u_y²/ly² + u_z²/lz²)``, ``u = Rₖᵀ r/|r|`` (for ``lz`` → the
    2D formula in the cluster's x–y plane).

    Defaults. Bochud et al. give, for 128 × 128 mammographic patches, K̄ = 150, N̄ = 20,
    Lx = 5, Ly = 2, α = 2.1, β = 0.5, σ = 12. Here the blob shape is theirs in voxel units
    (lx = 5, ly = lz = 2: a prolate blob, α = 2.1, β = 0.5), the cluster spread is scaled with
    the field of view (σ = 12 · 32/128 = 3 voxels for the 32-voxel cube), ``k_bar = 10``
    clusters per cube and ``n_bar = 20`` blobs per cluster, and cluster centres are drawn in
    a margin of 2σ per side (as in Bochud et al.'s generator). ``amplitude`` scales the blobs
    (1 = Bochud's unit blobs).

    Every blob is evaluated at every voxel (:meth:`evaluate`), in blocks of blobs to bound
    memory: blobs with β < 1 have long tails that a cut-off would visibly clip (with the
    defaults a blob is still worth ``exp(-α·32^β/lx)`` ≈ 0.09 at 32 voxels along its long axis,
    and a volume has about 520 of them), and far from its centre a blob is too anisotropic
    for a coarse grid to carry it to 1e-4 of the field's standard deviation. Float32
    round-off against the direct float64 sum (:func:`blobs_reference`) is bounded by
    :meth:`rounding_bound`. Because clusters beyond the
    padding are absent, the texture is not exactly stationary: with long-tailed blobs its
    ensemble mean is largest at the centre and lower towards the faces (:meth:`mean` gives
    it per voxel; :meth:`stationary_mean` is the limit of an infinite padding). With the
    defaults it is 16.5 at the centre voxel, 13.7 at the centre of a face and 9.8 at a corner
    (times ``amplitude``), against 175 for an infinite padding. There is no
    closed-form covariance (``has_analytic_covariance`` is False): estimate it from samples.

    Args:
        size: cube side or ``(D, H, W)``, voxels.
        k_bar: mean number of clusters per cube volume (K̄), >= 0.
        n_bar: mean number of blobs per cluster (N̄), >= 0.
        lx, ly, lz: blob semi-axes ``Lx, Ly, Lz``, voxels (> 0).
        alpha: α > 0, blob sharpness.
        beta: β > 0, blob profile exponent.
        sigma: σ > 0, standard deviation of the blob offsets about their cluster centre, voxels.
        amplitude: blob peak value, data units.
        padding: voxels added on every side for the cluster centres; ``None`` = ``2 · sigma``.

    Example:
        >>> texture = ClusteredLumpy(size=8, k_bar=2.0, n_bar=5.0)
        >>> texture.sample(range(3), seed=0).shape
        torch.Size([3, 8, 8, 8])
    """

    has_analytic_covariance = False

    def __init__(
        self,
        *,
        size: int | Sequence[int] = 32,
        k_bar: float = 10.0,
        n_bar: float = 20.0,
        lx: float = 5.0,
        ly: float = 2.0,
        lz: float = 2.0,
        alpha: float = 2.1,
        beta: float = 0.5,
        sigma: float = 3.0,
        amplitude: float = 1.0,
        padding: float | None = None,
    ) -> None:
        super().__init__(as_size(size))
        self.k_bar = as_real("k_bar", k_bar, nonnegative=True)
        self.n_bar = as_real("n_bar", n_bar, nonnegative=True)
        self.lx = as_real("lx", lx, positive=True)
        self.ly = as_real("ly", ly, positive=True)
        self.lz = as_real("lz", lz, positive=True)
        self.alpha = as_real("alpha", alpha, positive=True)
        self.beta = as_real("beta", beta, positive=True)
        self.sigma = as_real("sigma", sigma, positive=True)
        self.amplitude = as_real("amplitude", amplitude)
        if padding is None:
            padding = 2.0 * self.sigma
        self.padding = as_real("padding", padding, nonnegative=True)
        self._box = cube_bounds(self.shape, self.padding)
        self.box_volume = float((self._box[:, 1] - self._box[:, 0]).prod())
        #: Mean number of clusters in the padded box.
        self.expected_clusters = self.k_bar * self.box_volume / self.numel

    @property
    def lengths(self) -> tuple[float, float, float]:
        """Blob semi-axes ``(lx, ly, lz)`` along the cluster frame's axes 0, 1, 2."""
        return (self.lx, self.ly, self.lz)

    # ------------------------------------------------------------------ sampling

    def draw_blobs(self, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """One volume's blobs: centres ``(N, 3)`` and their cluster rotations ``(N, 3, 3)``.

        Draw order: cluster count, cluster centres, rotations, blob counts, blob offsets.
        """
        rate = torch.tensor([self.expected_clusters], dtype=torch.float64)
        clusters = int(torch.poisson(rate, generator=generator)[0])
        lo, hi = self._box[:, 0], self._box[:, 1]
        centres = lo + torch.rand((clusters, 3), generator=generator, dtype=torch.float64) * (
            hi - lo
        )
        rotations = random_rotations(clusters, generator)
        counts = torch.poisson(
            torch.full((clusters,), self.n_bar, dtype=torch.float64), generator=generator
        ).to(torch.int64)
        offsets = torch.randn((int(counts.sum()), 3), generator=generator, dtype=torch.float64)
        positions = torch.repeat_interleave(centres, counts, dim=0) + self.sigma * offsets
        return positions, torch.repeat_interleave(rotations, counts, dim=0)

    def _sample(self, generators: list[torch.Generator], out: torch.Tensor) -> torch.Tensor:
        def draw(lo: int, hi: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
            return [self.draw_blobs(generators[b]) for b in range(lo, hi)]

        blobs = [item for chunk in parallel_chunks(draw, len(generators)) for item in chunk]
        return self.evaluate(blobs, out=out)

    def reference(self, positions: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """One volume of these blobs by the direct float64 sum (:func:`blobs_reference`), with
        this texture's blob shape and amplitude: what :meth:`evaluate` is tested against."""
        return blobs_reference(
            positions,
            rotations,
            self.shape,
            lengths=self.lengths,
            alpha=self.alpha,
            beta=self.beta,
            amplitude=self.amplitude,
        )

    def evaluate(
        self,
        blobs: list[tuple[torch.Tensor, torch.Tensor]],
        *,
        device=None,
        out: torch.Tensor | None = None,
        tail_radius: float | None = None,
    ) -> torch.Tensor:
        """Volumes from blobs (positions, rotations) per volume: float32 ``(B, D, H, W)``.

        ``|r|^β / L(u) = |r|^(β-1)·sqrt(rᵀ M r)`` with ``M = R diag(1/L²) Rᵀ``. The quadratic
        form and ``|r|²`` are assembled from per-axis difference tables of the volume's blobs
        (:func:`_difference_tables`), so a block of blobs costs a few broadcast passes over
        ``(blobs, D, H, W)`` (:func:`_blob_values`); every blob is evaluated at every voxel.
        On the CPU the volumes are split between threads (:mod:`torchstereo.volumes._parallel`).

        Args:
            blobs: per volume, blob centres ``(N, 3)`` and rotations ``(N, 3, 3)``
                (:meth:`draw_blobs`).
            device: where the volumes are made when ``out`` is not given.
            out: optional contiguous float32 ``(B, D, H, W)`` tensor to write into and return.
            tail_radius: ``None`` (the model), or a radius ``R > 0`` in voxels: a blob is then
                left out of each slab of ``TAIL_SLAB`` z-planes that lies farther than ``R``
                from it along z. Only for measuring what cutting the |r|^β tail costs
                (``python -m torchstereo.bench speed-vs-error --parts clustered``): each blob
                left out is worth up to ``exp(-α R^β / max L)`` at every voxel of the slab
                (:meth:`tail_bound`), about 0.09 for ``R = 32`` with the defaults, so the
                cut tail is never small here.
        """
        if tail_radius is not None:
            tail_radius = as_real("tail_radius", tail_radius, positive=True)
        batch = len(blobs)
        if out is None:
            device = torch.device("cpu") if device is None else torch.device(device)
            out = torch.empty((batch, *self.shape), dtype=torch.float32, device=device)
        device = out.device
        out.zero_()
        # Blocks of about 2 MiB of float32 values per work buffer on the CPU (they stay in
        # cache); on a GPU a volume's blobs fit in one block.
        budget = (2 << 20) if device.type == "cpu" else (1 << 28)
        block = max(1, budget // (4 * self.numel))

        def run(lo: int, hi: int) -> None:
            # two work buffers per worker, reused by every block (no fresh memory per block)
            scratch = torch.empty((2, block * self.numel), dtype=torch.float32, device=device)
            for b in range(lo, hi):
                positions, rotations = blobs[b]
                if positions.shape[0]:
                    self._evaluate_volume(positions, rotations, out[b], scratch, tail_radius)

        if device.type == "cpu":
            parallel_chunks(run, batch, min_per_worker=1)
        else:
            run(0, batch)
        if self.amplitude != 1.0:
            out.mul_(self.amplitude)
        return out

    def _evaluate_volume(
        self,
        positions: torch.Tensor,
        rotations: torch.Tensor,
        volume: torch.Tensor,
        scratch: torch.Tensor,
        tail_radius: float | None,
    ) -> None:
        """One volume's blob sum (unit amplitude) into ``volume`` ``(D, H, W)``, block by block."""
        device = volume.device
        # ρ from the drawn centres where they are (the CPU), not by a copy back from the device
        positions = positions.to(torch.float64)
        reach = float(positions.norm(dim=1).max())
        if tail_radius is not None:  # sorted along z: a slab's blobs are then a contiguous run
            order = torch.argsort(positions[:, 0])
            positions, rotations = positions[order], rotations[order]
        slabs = self._slabs(positions[:, 0].contiguous(), tail_radius)  # on the host
        positions = to_device(positions, device)
        tables = _difference_tables(self, positions, rotations, reach=reach)
        block = scratch.shape[1] // self.numel
        for z0, z1, first, last in slabs:
            for start in range(first, last, block):
                stop = min(last, start + block)
                values = _blob_values(self, tables, start, stop, z0, z1, scratch)
                volume[z0:z1] += values.sum(0)

    def _slabs(self, z: torch.Tensor, tail_radius: float | None) -> list[tuple[int, int, int, int]]:
        """``(z0, z1, first, last)``: planes ``[z0, z1)`` get blobs ``[first, last)``.

        Without a tail radius one slab, the whole cube, with every blob; with one, slabs of
        ``TAIL_SLAB`` planes with the blobs (sorted by ``z``) within ``R`` of them along z.
        """
        depth = self.shape[0]
        if tail_radius is None:
            return [(0, depth, 0, z.numel())]
        centres = axis_centres(depth, device=z.device)
        cuts = list(range(0, depth, TAIL_SLAB)) + [depth]
        slabs = []
        for z0, z1 in zip(cuts[:-1], cuts[1:], strict=True):
            first = int(torch.searchsorted(z, centres[z0 : z0 + 1] - tail_radius))
            last = int(torch.searchsorted(z, centres[z1 - 1 : z1] + tail_radius, right=True))
            slabs.append((z0, z1, first, last))
        return slabs

    def tail_bound(self, n_left_out: float, tail_radius: float) -> float:
        """Largest change of a voxel when ``n_left_out`` blobs farther than ``tail_radius``
        from it are left out (:meth:`evaluate`): ``N·|a|·exp(-α R^β / max L)``."""
        largest = math.exp(-self.alpha * tail_radius**self.beta / max(self.lengths))
        return float(n_left_out) * abs(self.amplitude) * largest

    def rounding_bound(self, n_blobs: int, peak: float) -> float:
        """Largest float32 round-off of :meth:`evaluate` at a voxel against the exact sum of
        ``n_blobs`` blobs, ``peak`` the largest |value| of the sum (``u = 2⁻²⁴``).

        A blob's exponent ``E = α·|d|^(β-1)·sqrt(dᵀ M d)`` carries a relative error below
        ``(6κ + 8 + 2|β - 1|)·u`` with ``κ = (max L/min L)²`` (the cancellation bound of
        ``dᵀ M d``, :func:`_difference_tables`, halved by the square root; the rounded
        differences and the other operations, the power of ``|d|²`` included), worth at most
        ``E·e^(-E) ≤ 1/e`` times that in the blob's value, plus ``u`` from exp; adding ``N``
        values adds at most ``N·u·peak``, and the amplitude ``u·peak``.
        """
        kappa = (max(self.lengths) / min(self.lengths)) ** 2
        per_blob = (6 * kappa + 8 + 2 * abs(self.beta - 1.0)) / math.e + 1.0
        u = 2.0**-24
        return float(n_blobs * u * (abs(self.amplitude) * per_blob + peak) + u * peak)

    # ------------------------------------------------------------------ moments

    def _radius_power_mean(self, power: float, nodes=None) -> float:
        """Sphere average of ``L(u)^power``."""
        u, w = _sphere_nodes() if nodes is None else nodes
        radius = 1.0 / np.sqrt((u**2 / np.array(self.lengths) ** 2).sum(1))
        return float((w * radius**power).sum() / (4 * np.pi))

    def blob_integral(self) -> float:
        """``∫ l(r) d³r = Γ(3/β)/β · α^(-3/β) · ∫_{S²} L(u)^(3/β) du`` (radial part closed form)."""
        k = 3.0 / self.beta
        sphere = 4 * np.pi * self._radius_power_mean(k)
        return float(scipy.special.gamma(k) / self.beta * self.alpha ** (-k) * sphere)

    def stationary_mean(self) -> float:
        """Mean of the texture for an infinite padding: ``a·(K̄/V)·N̄·∫ l``."""
        return self.amplitude * self.k_bar / self.numel * self.n_bar * self.blob_integral()

    def mean(self, voxels) -> torch.Tensor:
        """Exact ensemble mean of the sampled texture at flat ``voxels``: float64 ``(n,)``.

        By Campbell's theorem, blob centres have intensity ``(K̄/V)·N̄·W(p)`` with
        ``W(p) = Π_k ½[erf((hi_k - p_k)/(σ√2)) - erf((lo_k - p_k)/(σ√2))]`` (the padded box
        blurred by the offsets), so ``E b(r) = a (K̄/V) N̄ ∫ W(r + ρu) l̄(ρ) ρ² dρ du`` with the
        orientation-averaged blob ``l̄(ρ) = (1/4π) ∫ exp(-α ρ^β / L(v)) dv``. Both sphere
        integrals use a Gauss–Legendre × trapezoid product rule and the radial one adaptive
        quadrature (``scipy.integrate.quad_vec``).
        """
        import scipy.integrate  # imported where used: slow to load, and only this needs it

        points = voxel_centres(as_voxels(voxels, self.shape), self.shape).numpy()
        u, w = _sphere_nodes()
        radius = 1.0 / np.sqrt((u**2 / np.array(self.lengths) ** 2).sum(1))
        lo, hi = self._box[:, 0].numpy(), self._box[:, 1].numpy()
        s2 = self.sigma * math.sqrt(2.0)
        half_diagonal = float(np.linalg.norm((hi - lo) / 2))
        rho_max = half_diagonal + float(np.abs(points).max(initial=0.0)) + 10 * self.sigma

        def integrand(rho: float) -> np.ndarray:
            blob = float((w * np.exp(-self.alpha * rho**self.beta / radius)).sum()) / (4 * np.pi)
            where = points[:, None, :] + rho * u[None, :, :]  # (n, nodes, 3)
            weight = np.prod(
                0.5 * (scipy.special.erf((hi - where) / s2) - scipy.special.erf((lo - where) / s2)),
                axis=-1,
            )
            return rho**2 * blob * (weight * w).sum(-1)

        integral, _ = scipy.integrate.quad_vec(integrand, 0.0, rho_max, epsrel=1e-7, epsabs=0.0)
        density = self.amplitude * self.k_bar / self.numel * self.n_bar
        return torch.from_numpy(density * np.asarray(integral, dtype=np.float64))

    def mean_value(self) -> float:
        """Ensemble mean at the centre voxel ``(D//2, H//2, W//2)`` (see :meth:`mean`)."""
        depth, height, width = self.shape
        centre = (depth // 2) * height * width + (height // 2) * width + width // 2
        return float(self.mean([centre])[0])

    def _config(self) -> dict:
        return {
            "size": self.shape,
            "k_bar": self.k_bar,
            "n_bar": self.n_bar,
            "lx": self.lx,
            "ly": self.ly,
            "lz": self.lz,
            "alpha": self.alpha,
            "beta": self.beta,
            "sigma": self.sigma,
            "amplitude": self.amplitude,
            "padding": self.padding,
        }


#: z-planes per slab when :meth:`ClusteredLumpy.evaluate` cuts the tails (``tail_radius``).
TAIL_SLAB = 8


@dataclass(frozen=True)
class _Tables:
    """Per-axis difference tables of one volume's blobs, float32 (:func:`_difference_tables`).

    With ``d = r - p`` and ``M`` the blob's metric: ``rᵀ M r`` (here ``dᵀ M d``) is
    ``zy[z, y] + zx[z, x] + yx[y, x]`` and ``|d|²`` is ``z2[z] + yx2[y, x]``.
    """

    zy: torch.Tensor  # (n, D, H): M_zz dz² + M_yy dy² + 2 M_zy dz dy
    zx: torch.Tensor  # (n, D, W): 2 M_zx dz dx
    yx: torch.Tensor  # (n, H, W): M_xx dx² + 2 M_yx dy dx
    z2: torch.Tensor  # (n, D): dz², plus 1e-30 so that |d|² > 0 at a blob's centre
    yx2: torch.Tensor  # (n, H, W): dy² + dx²
    #: dᵀ M d may round below 0 (only for a very elongated blob): clamp it at 0.
    clamp_form: bool
    #: an exponent may pass 69: clamp it (no float32 subnormals, whose arithmetic is slow).
    clamp_exponent: bool


def _difference_tables(
    texture: ClusteredLumpy,
    positions: torch.Tensor,
    rotations: torch.Tensor,
    *,
    reach: float | None = None,
) -> _Tables:
    """The tables of :class:`_Tables` for blobs ``positions`` ``(n, 3)`` float64 (on the
    evaluation device) and their rotations ``(n, 3, 3)``; ``reach`` is the largest distance
    of a blob from the cube centre (computed from ``positions`` when not given).

    The differences ``d`` are formed in float64 and rounded once to float32; every entry
    of a table then comes from the same rounded ``d``. Clamps are asked for only where
    round-off or the range can need them: ``dᵀ M d ≥ λ_min|d|²`` while its rounding error is
    below ``12u·λ_max|d|²`` (three tables of at most six float32 terms, ``u = 2⁻²⁴``), so it
    stays positive when ``λ_max/λ_min = (max L/min L)² < 1e5``; and the exponent
    ``α·|d|^β / L(u)`` is at most ``α·ρ^β / min L`` with ρ the largest blob–voxel distance.
    """
    device = positions.device
    rotations = rotations.to(torch.float64)  # on the host, where they were drawn
    inv_len2 = torch.tensor(texture.lengths, dtype=torch.float64, device=rotations.device) ** -2
    metric = rotations @ torch.diag(inv_len2) @ rotations.transpose(1, 2)
    metric = to_device(metric, device, torch.float32)
    dz, dy, dx = (
        (axis_centres(n, device=device)[None, :] - positions[:, k, None]).to(torch.float32)
        for k, n in enumerate(texture.shape)
    )
    m = metric[:, :, :, None, None]  # broadcast over two axes
    zy = m[:, 0, 0] * (dz * dz)[:, :, None] + m[:, 1, 1] * (dy * dy)[:, None, :]
    zy += 2 * m[:, 0, 1] * dz[:, :, None] * dy[:, None, :]
    zx = 2 * m[:, 0, 2] * dz[:, :, None] * dx[:, None, :]
    yx = m[:, 2, 2] * (dx * dx)[:, None, :] + 2 * m[:, 1, 2] * dy[:, :, None] * dx[:, None, :]
    half_diagonal = math.hypot(*(n / 2 for n in texture.shape))
    if reach is None:
        reach = float(positions.norm(dim=1).max())
    reach += half_diagonal
    lengths = texture.lengths
    return _Tables(
        zy=zy,
        zx=zx,
        yx=yx,
        z2=dz * dz + 1e-30,
        yx2=(dy * dy)[:, :, None] + (dx * dx)[:, None, :],
        clamp_form=(max(lengths) / min(lengths)) ** 2 >= 1e5,
        clamp_exponent=texture.alpha * reach**texture.beta / min(lengths) > 69.0,
    )


def _blob_values(
    texture: ClusteredLumpy,
    tables: _Tables,
    start: int,
    stop: int,
    z0: int,
    z1: int,
    scratch: torch.Tensor,
) -> torch.Tensor:
    """``exp(-α·|d|^(β-1)·sqrt(dᵀ M d))`` of blobs ``[start, stop)`` on planes ``[z0, z1)``:
    a float32 ``(n, z1 - z0, H, W)`` view of ``scratch[0]`` (``scratch[1]`` is overwritten).

    For Bochud's β = 0.5, ``|d|^(β-1) = 1/|d|`` under the square root:
    ``sqrt(dᵀ M d / |d|)``; exp(-69) ≈ 1e-30 bounds the values away from subnormals.
    """
    _, height, width = texture.shape
    n, planes = stop - start, z1 - z0
    size = n * planes * height * width
    t = scratch[0, :size].view(n, planes, height, width)
    torch.add(tables.zy[start:stop, z0:z1, :, None], tables.zx[start:stop, z0:z1, None, :], out=t)
    t += tables.yx[start:stop, None]  # dᵀ M d
    if tables.clamp_form:
        t.clamp_min_(0)
    exponent = texture.beta - 1.0
    if exponent != 0:  # t = sqrt(q · |d|^(2(β-1))) = |d|^(β-1)·sqrt(q)
        r2 = scratch[1, :size].view(n, planes, height, width)
        torch.add(tables.z2[start:stop, z0:z1, None, None], tables.yx2[start:stop, None], out=r2)
        if exponent == -0.5:
            t.div_(r2.sqrt_())
        else:
            t.mul_(r2.pow_(exponent))
    t.sqrt_().mul_(-texture.alpha)
    if tables.clamp_exponent:
        t.clamp_min_(-69.0)
    return t.exp_()

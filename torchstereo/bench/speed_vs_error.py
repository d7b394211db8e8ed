"""``python -m torchstereo.bench speed-vs-error``: what each shortcut costs in error, and what
each image buys in precision.

Four parts (``--parts``, all by default), each printed as a Markdown table:

``render``
    Views per second of S for MIP and absorption (α = 1 and a small α, ``--alpha``),
    ``--size``³ → ``--size``², β = 30°, batches of ``--batch`` white-noise volumes, for every
    backend × interpolation × samples per voxel (``--ks``): the median over interleaved repeats
    (each a loop of calls lasting ``--min-time`` seconds; slow variants on fewer volumes, so that
    one call stays under ``--call-budget``), next to the raw ``torch.randn`` rate and as a
    ratio to the exact traversal measured in the same process (the ratios survive a loaded
    machine better than the absolute rates; ``--threads 1`` survives it best). Beside each
    rate, the max and mean absolute pixel error against the exact traversal on the same 32
    white-noise and 32 lumpy volumes.
``snr``
    The final Stereo_V SNR (unknown-means estimator, Δ estimated from the two classes) of the
    same ``--n-images`` + ``--n-images`` volumes rendered by every ``plan`` variant, at
    ``--snr-size``³ (default 16³, p = 512); the difference from the exact traversal is paired
    (same images). Where S is linear (absorption with constant α) also the analytic SNR
    sqrt(Δᵀ (A K Aᵀ)⁺ Δ) with Δ = A s, A = ``renderer.matrix()`` and K the background's analytic
    covariance: a renderer's own error, free of sampling noise. ``grid_sample`` renders the same
    samples as ``plan`` (the ``render`` part prints the largest difference), so it has the same
    SNR.
``precision``
    Streaming covariance of Stereo_V images (exact MIP, 32³, β = 30°, a′ = 0.07; white-noise
    and lumpy backgrounds) on the paper's display scale L = 128 + 32·g′ (N(128, 32) for unit
    white noise, section 3), accumulated as the project does (float64 Chan updates), with a
    float32 Chan update and with the naive E[xxᵀ] − E[x]E[x]ᵀ in float32 and float64: relative
    error of the pooled covariance against a two-pass float64 reference, the resulting SNR
    error (or the estimator's refusal), images per second.
``convergence``
    SNR, exact interval and error against the number of images per class and the wall time of
    the streaming loop, for Ideal2D_E on white noise (truth ‖s‖/σ in closed form) and Stereo_V
    (MIP, 32³, β = 30°, white noise; reference: the estimate from all images), both built from
    the project's experiment configurations.

``--quick`` shrinks every size for a smoke run; ``--figures DIR`` writes the plots
``speed_vs_error.png`` and ``speed_vs_error_convergence.png``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from torchstereo.bench._common import header, median_seconds, randn_rate
from torchstereo.render import Renderer, Rig
from torchstereo.stats import (
    CovarianceAccumulator,
    Moments,
    batch_moments,
    min_images,
    snr_known_difference,
    snr_theoretical,
    snr_unknown_means,
)
from torchstereo.volumes import Gaussian3D, Lumpy, WhiteNoise, display_to_data

PARTS = ("render", "snr", "precision", "convergence")

#: The paper's display shift (section 3): data N(0, 1) are shown as N(128, 32) gray levels.
DISPLAY_OFFSET = 128.0
DISPLAY_SCALE = 32.0

#: Fractions of the largest N at which the convergence part evaluates the estimate (1,000,
#: 1,500, 2,000, 3,000, 5,000, 7,500, 10,000, 15,000, 20,000 and 30,000 of 30,000).
CHECKPOINT_FRACTIONS = (1 / 30, 1 / 20, 1 / 15, 1 / 10, 1 / 6, 1 / 4, 1 / 3, 1 / 2, 2 / 3, 1)

FULL = dict(
    size=32,
    snr_size=16,
    n_images=3000,
    precision_images=5000,
    convergence_images=30000,
    batch=256,
    repeats=3,
    ks=[1, 2, 4, 8],
    min_time=0.3,
)
QUICK = dict(
    size=16,
    snr_size=8,
    n_images=400,
    precision_images=400,
    convergence_images=2000,
    batch=64,
    repeats=2,
    ks=[1, 2],
    min_time=0.0,
)

# Signal of the snr part (data units), chosen so that the exact renderer's SNR is about 3 at
# 16³: the paper's centred spot of variance 3 for MIP and α < 1; for α = 1, which shows only the
# first voxel each ray hits, the spot sits 1.5 voxels under the front face (voxel-index depth
# D − 2), where both cameras see it.
SNR_AMPLITUDE = {
    ("white", "mip"): 1.5,
    ("white", "front"): 1.15,
    ("white", "absorption"): 0.9,
    ("lumpy", "mip"): 0.2,
    ("lumpy", "front"): 0.1,
    ("lumpy", "absorption"): 0.14,
}


@dataclass(frozen=True)
class Variant:
    """One way of rendering: backend, interpolation and samples per voxel."""

    backend: str
    interpolation: str
    k: int

    @property
    def exact(self) -> bool:
        return self.interpolation == "exact"

    def renderer(self, rig: Rig, method: str, alpha: float) -> Renderer:
        return Renderer(
            rig=rig,
            method=method,
            alpha=alpha,
            backend=self.backend,
            interpolation=self.interpolation,
            samples_per_voxel=self.k,
        )


def variants(ks: list[int], backends: tuple[str, ...] = ("plan", "grid_sample")) -> list[Variant]:
    """The exact traversal first, then every sampled backend × interpolation × k."""
    out = [Variant("plan", "exact", 1)]
    for backend in backends:
        for interpolation in ("nearest", "trilinear"):
            out.extend(Variant(backend, interpolation, k) for k in ks)
    return out


def methods(alpha: float) -> list[tuple[str, str, float]]:
    """(label, method, α) of the renderers studied."""
    return [
        ("MIP", "mip", 1.0),
        ("abs α=1", "absorption", 1.0),
        (f"abs α={alpha:g}", "absorption", alpha),
    ]


def _markdown(columns: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _fmt(x: float, spec: str = ".3g") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


# ---------------------------------------------------------------------------------------------
# Renderer throughput and pixel error


def timed_call(fn, min_seconds: float) -> float:
    """Mean wall seconds per call of ``fn()``, calling it until ``min_seconds`` have passed (at
    least once): a fast renderer is then timed over as long a window as a slow one, so that a
    burst of load on a shared machine does not decide its rate."""
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return elapsed / calls


def _timing_batch(renderer: Renderer, volumes: Tensor, budget_s: float) -> int:
    """Volumes per timed call: all of ``volumes`` unless a warm-up call on 8 predicts more than
    ``budget_s`` seconds, then as many as fit the budget (at least 8)."""
    pilot = min(8, len(volumes))
    seconds = median_seconds(lambda: renderer(volumes[:pilot]), repeats=1, warmup=1)
    fit = int(budget_s * pilot / max(seconds, 1e-9))
    return max(pilot, min(len(volumes), fit))


def render_part(args: argparse.Namespace) -> list[dict]:
    """Views/s and pixel errors against the exact traversal for every method × variant."""
    size = args.size
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    gen = torch.Generator().manual_seed(args.seed)
    volumes = torch.randn(args.batch, size, size, size, generator=gen)
    index = torch.arange(32)
    checks = {
        "white": WhiteNoise(size=size).sample(index, args.seed, stream=2),
        "lumpy": Lumpy(size=size).sample(index, args.seed, stream=2),
    }
    print(f"baseline torch.randn: {randn_rate(size**3, args.batch):,.0f} volumes/s of {size}³")
    rows = []
    largest_backend_gap = 0.0
    for label, method, alpha in methods(args.alpha):
        configs = variants(args.ks)
        renderers = [v.renderer(rig, method, alpha) for v in configs]
        exact = {name: renderers[0](g) for name, g in checks.items()}
        images = {}
        for v, r in zip(configs, renderers, strict=True):
            images[v] = {name: r(g) for name, g in checks.items()}
        for v in configs:
            if v.backend == "grid_sample":
                twin = Variant("plan", v.interpolation, v.k)
                for name in checks:
                    gap = float((images[v][name] - images[twin][name]).abs().max())
                    largest_backend_gap = max(largest_backend_gap, gap)
        # A variant whose batch would take longer than the budget (grid_sample with many
        # samples: 100× slower) is timed on fewer volumes; the rate is compute-bound there.
        batches = [_timing_batch(r, volumes, args.call_budget) for r in renderers]
        # Repeats interleaved across variants: a change of load hits all of them alike.
        times: list[list[float]] = [[] for _ in renderers]
        for _ in range(args.repeats):
            for r, b, ts in zip(renderers, batches, times, strict=True):
                ts.append(timed_call(lambda r=r, b=b: r(volumes[:b]), args.min_time))
        rates = [
            b * rig.n_cameras / statistics.median(ts) for b, ts in zip(batches, times, strict=True)
        ]
        for v, b, rate in zip(configs, batches, rates, strict=True):
            row = dict(
                method=label,
                backend=v.backend,
                interpolation=v.interpolation,
                k=None if v.exact else v.k,
                batch=b,
                views_per_s=rate,
                ratio=rate / rates[0],
            )
            for name in checks:
                err = (images[v][name] - exact[name]).abs()
                row[f"{name}_max"] = float(err.max())
                row[f"{name}_mean"] = float(err.mean())
                row[f"{name}_std"] = float(exact[name].std())
            rows.append(row)
    stds = {name: rows[0][f"{name}_std"] for name in checks}
    print(
        f"pixel std of the exact MIP images: white {stds['white']:.3g}, lumpy "
        f"{stds['lumpy']:.3g} (data units); largest |grid_sample − plan| for the same "
        f"interpolation and k: {largest_backend_gap:.2g}"
    )
    table = [
        [
            r["method"],
            r["backend"],
            r["interpolation"],
            "—" if r["k"] is None else str(r["k"]),
            str(r["batch"]),
            f"{r['views_per_s']:,.0f}",
            f"{r['ratio']:.2f}",
            _fmt(r["white_max"]),
            _fmt(r["white_mean"]),
            _fmt(r["lumpy_max"]),
            _fmt(r["lumpy_mean"]),
        ]
        for r in rows
    ]
    columns = [
        "S",
        "backend",
        "interp.",
        "k",
        "batch",
        "views/s",
        "× exact",
        "white max",
        "white mean",
        "lumpy max",
        "lumpy mean",
    ]
    print(_markdown(columns, table))
    return rows


# ---------------------------------------------------------------------------------------------
# Final SNR of each variant (same images) and, for linear S, the analytic SNR


def _snr_signal(background: str, method: str, alpha: float, size: int) -> Tensor:
    key = "front" if method == "absorption" and alpha == 1.0 else method
    center = (size - 2.0, (size - 1) / 2, (size - 1) / 2) if key == "front" else None
    amplitude = SNR_AMPLITUDE[(background, key)]
    return Gaussian3D(size=size, variance=3.0, amplitude=amplitude, center=center).volume()


def analytic_snr(renderer: Renderer, signal: Tensor, covariance: Tensor):
    """SNR of a linear S from K_L = A K Aᵀ and Δ = A s (``snr_theoretical``).

    ``covariance`` is the background's full ``(D·H·W, D·H·W)`` covariance; only the voxels some
    pixel reads enter the product (as in :func:`torchstereo.runner.analytic_covariance`, which
    recomputes K per call and would dominate here).
    """
    matrix = renderer.matrix().coalesce()
    rows, cols = matrix.indices()
    voxels, local = torch.unique(cols, return_inverse=True)
    a_sub = torch.zeros(matrix.shape[0], voxels.numel(), dtype=torch.float64)
    a_sub.index_put_((rows, local), matrix.values(), accumulate=True)
    k_sub = covariance.index_select(0, voxels).index_select(1, voxels)
    delta = a_sub @ signal.reshape(-1).double().index_select(0, voxels)
    return snr_theoretical(delta, a_sub @ k_sub @ a_sub.T)


def snr_part(args: argparse.Namespace) -> list[dict]:
    """Unknown-means SNR of the same images through every ``plan`` variant; analytic if linear."""
    size, n_images = args.snr_size, args.n_images
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    p = 2 * size * size
    configs = variants(args.ks, backends=("plan",))
    backgrounds = {"white": WhiteNoise(size=size), "lumpy": Lumpy(size=size)}
    rows = []
    for bg_name, background in backgrounds.items():
        setups = []
        for label, method, alpha in methods(args.alpha):
            renderers = [v.renderer(rig, method, alpha) for v in configs]
            accs = [(CovarianceAccumulator(p), CovarianceAccumulator(p)) for _ in configs]
            signal = _snr_signal(bg_name, method, alpha, size)
            setups.append((label, method, signal, renderers, accs))
        start = time.perf_counter()
        for first in range(0, n_images, 500):
            index = torch.arange(first, min(first + 500, n_images))
            absent = background.sample(index, args.seed, stream=0)
            present = background.sample(index, args.seed, stream=1)
            for _, _, signal, renderers, accs in setups:
                scene = present + signal
                for r, (acc_absent, acc_present) in zip(renderers, accs, strict=True):
                    acc_absent.update(r(absent).reshape(len(index), -1))
                    acc_present.update(r(scene).reshape(len(index), -1))
        covariance = None
        for label, _, signal, renderers, accs in setups:
            estimates = [snr_unknown_means(*pair) for pair in accs]
            analytic = [None] * len(configs)
            if renderers[0].is_linear and background.has_analytic_covariance:
                if covariance is None:
                    covariance = background.covariance(torch.arange(size**3))
                analytic = [analytic_snr(r, signal, covariance) for r in renderers]
            for v, est, ana in zip(configs, estimates, analytic, strict=True):
                rows.append(
                    dict(
                        background=bg_name,
                        method=label,
                        interpolation=v.interpolation,
                        k=None if v.exact else v.k,
                        snr=est.snr,
                        ci_low=est.ci_low,
                        ci_high=est.ci_high,
                        rank=est.rank,
                        paired_error=est.snr - estimates[0].snr,
                        analytic=None if ana is None else ana.snr,
                        analytic_error=None if ana is None else ana.snr - analytic[0].snr,
                    )
                )
        print(f"snr part, {bg_name}: {time.perf_counter() - start:.1f} s")
    print(
        f"Stereo_V-style SNR at {size}³ → 2 × {size}² (p = {p}), β = {args.beta:g}°, "
        f"{n_images} + {n_images} images, unknown means; analytic: sqrt(Δᵀ(AKAᵀ)⁺Δ), Δ = As"
    )
    table = [
        [
            r["background"],
            r["method"],
            r["interpolation"],
            "—" if r["k"] is None else str(r["k"]),
            f"{r['snr']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]",
            str(r["rank"]),
            f"{r['paired_error']:+.3f}",
            _fmt(r["analytic"], ".3f"),
            "—" if r["analytic_error"] is None else f"{r['analytic_error']:+.3f}",
        ]
        for r in rows
    ]
    columns = [
        "background",
        "S",
        "interp.",
        "k",
        "SNR [95% CI]",
        "rank",
        "− exact (paired)",
        "analytic",
        "analytic − exact",
    ]
    print(_markdown(columns, table))
    return rows


# ---------------------------------------------------------------------------------------------
# Accumulation precision


def chan_update32(state: Moments | None, x: Tensor) -> Moments:
    """The Chan update of DESIGN statistics §5 carried out entirely in float32 (full GEMM)."""
    b = x.shape[0]
    mean_b = x.mean(dim=0)
    centred = x - mean_b
    scatter_b = centred.T @ centred
    if state is None:
        return Moments(b, mean_b, scatter_b)
    n = state.n + b
    delta = mean_b - state.mean
    mean = state.mean + delta * (b / n)
    scatter = state.scatter + scatter_b + torch.outer(delta, delta) * (state.n * b / n)
    return Moments(n, mean, scatter)


def naive_update(state: tuple[int, Tensor, Tensor] | None, x: Tensor, dtype: torch.dtype):
    """Raw sums (n, Σx, Σxxᵀ) in ``dtype``: the E[xxᵀ] − E[x]E[x]ᵀ accumulation DESIGN forbids."""
    x = x.to(dtype)
    if state is None:
        return x.shape[0], x.sum(dim=0), x.T @ x
    n, s1, s2 = state
    return n + x.shape[0], s1 + x.sum(dim=0), s2.addmm_(x.T, x)


def naive_moments(state: tuple[int, Tensor, Tensor]) -> Moments:
    """Mean and scatter Σxxᵀ − n·x̄x̄ᵀ from the raw sums, in their dtype, then upcast."""
    n, s1, s2 = state
    mean = s1 / n
    return Moments(n, mean.double(), (s2 - n * torch.outer(mean, mean)).double())


def _accumulator_from(moments: Moments) -> CovarianceAccumulator:
    acc = CovarianceAccumulator(moments.mean.numel())
    return acc.load_state_dict(
        {
            "p": acc.p,
            "n": moments.n,
            "mean": moments.mean.double(),
            "scatter": moments.scatter.double(),
        }
    )


class _Streaming:
    """One accumulation method: ``update(x)`` per batch, ``moments()`` (float64) at the end."""

    def __init__(self, kind: str, p: int) -> None:
        self.kind, self.state = kind, None
        self.acc = CovarianceAccumulator(p) if kind == "float64 Chan" else None

    def update(self, x: Tensor) -> None:
        if self.kind == "float64 Chan":
            self.acc.update(x)
        elif self.kind == "float32 Chan":
            self.state = chan_update32(self.state, x)
        else:
            dtype = torch.float32 if self.kind == "float32 naive" else torch.float64
            self.state = naive_update(self.state, x, dtype)

    def moments(self) -> Moments:
        if self.kind == "float64 Chan":
            return Moments(self.acc.n, self.acc.mean, self.acc.scatter)
        if self.kind == "float32 Chan":
            return Moments(self.state.n, self.state.mean.double(), self.state.scatter.double())
        return naive_moments(self.state)


ACCUMULATORS = {
    "float64 Chan": "float64 Chan (the project's)",
    "float32 Chan": "float32 Chan",
    "float32 naive": "float32 naive E[xxᵀ] − E[x]E[x]ᵀ",
    "float64 naive": "float64 naive E[xxᵀ] − E[x]E[x]ᵀ",
}


def _precision_rows(data: dict[int, Tensor], batch: int) -> tuple[list[dict], object]:
    """Every accumulator of :data:`ACCUMULATORS` on the same two classes of float32 images."""
    n_absent, p = data[0].shape
    reference = {s: batch_moments(x) for s, x in data.items()}  # two-pass float64

    def pooled(moments: dict[int, Moments]) -> Tensor:
        return (moments[0].scatter + moments[1].scatter) / (n_absent + data[1].shape[0] - 2)

    def estimate(moments: dict[int, Moments]):
        return snr_unknown_means(_accumulator_from(moments[0]), _accumulator_from(moments[1]))

    k_ref, snr_ref = pooled(reference), estimate(reference)
    moments: dict[str, dict[int, Moments]] = {kind: {} for kind in ACCUMULATORS}
    times: dict[str, list[float]] = {kind: [] for kind in ACCUMULATORS}
    for stream, x in data.items():
        streams = {kind: _Streaming(kind, p) for kind in ACCUMULATORS}
        for first in range(0, x.shape[0], batch):
            chunk = x[first : first + batch]
            for kind, acc in streams.items():  # interleaved: load changes hit all alike
                t0 = time.perf_counter()
                acc.update(chunk)
                times[kind].append((time.perf_counter() - t0) / len(chunk))
        for kind, acc in streams.items():
            moments[kind][stream] = acc.moments()
    rows = []
    for kind, label in ACCUMULATORS.items():
        k = pooled(moments[kind])
        rel = float(torch.linalg.matrix_norm(k - k_ref) / torch.linalg.matrix_norm(k_ref))
        diag = float(((k.diagonal() - k_ref.diagonal()).abs() / k_ref.diagonal()).max())
        try:
            est = estimate(moments[kind])
            snr, snr_error, rank, note = est.snr, est.snr - snr_ref.snr, est.rank, ""
        except ValueError as error:  # e.g. an indefinite covariance, which the estimator refuses
            snr, snr_error, rank, note = math.nan, math.nan, None, str(error)
        rows.append(
            dict(
                accumulator=label,
                cov_rel_error=rel,
                diag_rel_error=diag,
                snr=snr,
                snr_error=snr_error,
                rank=rank,
                refused=note,
                images_per_s=1.0 / statistics.median(times[kind]),
            )
        )
    return rows, snr_ref


def precision_part(args: argparse.Namespace) -> list[dict]:
    """Covariance and SNR error of float32 / naive accumulation on display-scale Stereo_V data
    (white-noise and lumpy backgrounds, the paper's a′ = 0.07 spot)."""
    size, n_images, batch = args.size, args.precision_images, 500
    p = 2 * size * size
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    renderer = Renderer(rig=rig, method="mip")
    signal = Gaussian3D(size=size, variance=3.0, amplitude=display_to_data(0.07)).volume()
    all_rows = []
    for bg_name, background in (("white", WhiteNoise(size=size)), ("lumpy", Lumpy(size=size))):
        data = {}
        for stream in (0, 1):
            chunks = []
            for first in range(0, n_images, batch):
                index = torch.arange(first, min(first + batch, n_images))
                volumes = background.sample(index, args.seed, stream=stream)
                views = renderer(volumes + signal if stream else volumes)
                chunks.append(DISPLAY_OFFSET + DISPLAY_SCALE * views.reshape(len(index), -1))
            data[stream] = torch.cat(chunks)  # float32 display-scale values every method sees
        start = time.perf_counter()
        rows, snr_ref = _precision_rows(data, batch)
        print(
            f"precision, {bg_name}: accumulated and estimated in "
            f"{time.perf_counter() - start:.1f} s"
        )
        std = float(data[0].std(dim=0).mean())
        print(
            f"precision, {bg_name}: {n_images} + {n_images} Stereo_V images (exact MIP, {size}³, "
            f"β = {args.beta:g}°, a′ = 0.07), p = {p}, display scale {DISPLAY_OFFSET:g} + "
            f"{DISPLAY_SCALE:g}·g′ (pixel std {std:.3g} gray levels), batches of {batch}; "
            f"reference: two-pass float64, SNR {snr_ref.snr:.4f} (rank {snr_ref.rank})"
        )
        table = [
            [
                r["accumulator"],
                _fmt(r["cov_rel_error"], ".2e"),
                _fmt(r["diag_rel_error"], ".2e"),
                _fmt(r["snr"], ".4f") if not r["refused"] else f"refused: {r['refused']}",
                _fmt(r["snr_error"], "+.1e"),
                "—" if r["rank"] is None else str(r["rank"]),
                f"{r['images_per_s']:,.0f}",
                f"{r['images_per_s'] / rows[0]['images_per_s']:.2f}",
            ]
            for r in rows
        ]
        columns = [
            "accumulator",
            "‖K − K_ref‖_F/‖K_ref‖_F",
            "max diag rel. error",
            "SNR",
            "SNR − ref",
            "rank",
            "images/s",
            "× float64 Chan",
        ]
        print(_markdown(columns, table))
        for r in rows:
            r.update(background=bg_name, snr_ref=snr_ref.snr, pixel_std=std)
        all_rows += rows
    return all_rows


# ---------------------------------------------------------------------------------------------
# SNR and interval width against the number of images and wall time


def convergence_part(args: argparse.Namespace) -> dict[str, list[dict]]:
    """One streaming pass per observer, estimating at :data:`CHECKPOINT_FRACTIONS` of N."""
    from torchstereo.config import compose
    from torchstereo.display import Identity
    from torchstereo.runner import build_pipeline

    n_max, batch = args.convergence_images, 500
    observers = {
        "Ideal2D_E": "experiment=ideal2d_convergence",
        "Stereo_V": "experiment=stereo_v_white",
    }
    results = {}
    for name, experiment in observers.items():
        overrides = [f"size={args.size}", f"n_images={n_max}", f"seed={args.seed}", "report_at=[]"]
        cfg = compose([experiment, *overrides])
        pipe = build_pipeline(cfg)
        if not isinstance(pipe.display, Identity):
            raise ValueError(f"{name}: the convergence study assumes the identity display")
        spec, background, renderer = pipe.estimator, pipe.background, pipe.renderer
        height, width = pipe.image_shape
        classes = spec.classes
        if pipe.signal.space == "volume":
            signal_volume, signal_image = pipe.signal.volume(), None
            delta, truth = None, None
        else:
            signal_volume, signal_image = None, pipe.signal.image((height, width))
            delta = signal_image.expand(pipe.views, height, width).reshape(-1).double()
            truth = float(delta.norm()) / float(background.std)  # white noise: K = σ² I
        # images the covariance estimate needs, with p bounding the rank
        need = min_images(spec.name, pipe.p)
        per_class_min = math.ceil(need / len(classes))
        counts = {round(f * n_max) for f in CHECKPOINT_FRACTIONS}
        checkpoints = sorted({c for c in counts if c >= per_class_min} | {n_max})
        accs = {c: CovarianceAccumulator(pipe.p) for c in classes}
        rows, loop_s, done = [], 0.0, 0
        for target in checkpoints:
            t0 = time.perf_counter()
            while done < target:
                index = torch.arange(done, min(done + batch, target))
                for stream, c in enumerate(("absent", "present")):
                    if c not in classes:
                        continue
                    volumes = background.sample(index, cfg.seed, stream=stream)
                    if c == "present" and signal_volume is not None:
                        volumes = volumes + signal_volume
                    views = renderer(volumes)
                    if c == "present" and signal_image is not None:
                        views = views + signal_image
                    accs[c].update(views.reshape(len(index), -1))
                done = int(index[-1]) + 1
            loop_s += time.perf_counter() - t0
            t0 = time.perf_counter()
            if spec.name == "unknown_means":
                est = snr_unknown_means(accs["absent"], accs["present"], spec.level, spec.rtol)
            else:
                est = snr_known_difference(delta, accs["absent"], None, spec.level, spec.rtol)
            rows.append(
                dict(
                    n=target,
                    snr=est.snr,
                    ci_low=est.ci_low,
                    ci_high=est.ci_high,
                    rank=est.rank,
                    wall_s=loop_s,
                    estimate_s=time.perf_counter() - t0,
                )
            )
        reference = truth if truth is not None else rows[-1]["snr"]
        for row in rows:
            row["error"] = row["snr"] - reference
            row["half_width_rel"] = (row["ci_high"] - row["ci_low"]) / (2 * reference)
        results[name] = dict(
            rows=rows,
            truth=truth,
            reference=reference,
            p=pipe.p,
            estimator=spec.name,
            classes=len(classes),
        )
        what = (
            f"truth ‖s‖/σ = {truth:.4f}"
            if truth is not None
            else (f"reference: the estimate at N = {n_max}, {reference:.4f}")
        )
        print(f"convergence, {name} ({experiment}, p = {pipe.p}, {spec.name}; {what})")
        table = [
            [
                f"{r['n']:,}",
                f"{r['snr']:.4f}",
                f"[{r['ci_low']:.4f}, {r['ci_high']:.4f}]",
                f"{r['half_width_rel']:.2%}",
                f"{r['error']:+.4f}",
                f"{r['wall_s']:.1f}",
                f"{r['estimate_s']:.2f}",
            ]
            for r in rows
        ]
        columns = [
            "N per class",
            "SNR",
            "95% CI",
            "CI half-width / ref",
            "SNR − ref",
            "loop wall s",
            "estimate s",
        ]
        print(_markdown(columns, table))
    return results


# ---------------------------------------------------------------------------------------------
# Figures


def plot(results: dict, folder: Path) -> list[Path]:
    """The speed-versus-error scatter and the convergence plot (those parts that ran)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    folder.mkdir(parents=True, exist_ok=True)
    n = torch.get_num_threads()
    threads = f"{n} thread{'s' if n > 1 else ''}"
    written = []
    if "render" in results:
        rows = results["render"]
        labels = list(dict.fromkeys(r["method"] for r in rows))
        fig, axes = plt.subplots(1, len(labels), figsize=(4.2 * len(labels), 3.8), sharey=True)
        styles = {
            ("plan", "exact"): ("k", "*"),
            ("plan", "nearest"): ("tab:blue", "o"),
            ("plan", "trilinear"): ("tab:orange", "o"),
            ("grid_sample", "nearest"): ("tab:blue", "s"),
            ("grid_sample", "trilinear"): ("tab:orange", "s"),
        }
        for ax, label in zip(axes, labels, strict=True):
            for key, (color, marker) in styles.items():
                sel = [
                    r
                    for r in rows
                    if r["method"] == label and (r["backend"], r["interpolation"]) == key
                ]
                if not sel:
                    continue
                x = [r["white_mean"] for r in sel]
                y = [r["views_per_s"] for r in sel]
                ax.plot(
                    x,
                    y,
                    color=color,
                    marker=marker,
                    linestyle="-" if len(sel) > 1 else "",
                    markersize=10 if key[1] == "exact" else 6,
                    label=f"{key[0]} {key[1]}",
                )
                for r in sel:
                    if r["k"] is not None:
                        ax.annotate(
                            f"k={r['k']}",
                            (r["white_mean"], r["views_per_s"]),
                            textcoords="offset points",
                            xytext=(4, 3),
                            fontsize=7,
                        )
            ax.set_yscale("log")
            ax.set_xlabel("mean |pixel error| vs exact, white noise (data units)")
            ax.set_title(label)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylabel(f"throughput (views/s, CPU, {threads})")
        axes[-1].legend(fontsize=7, loc="best")
        fig.suptitle("Renderer speed versus pixel error, 32³ → 32², β = 30°")
        fig.tight_layout()
        path = folder / "speed_vs_error.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    if "convergence" in results:
        conv = results["convergence"]
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
        for (name, res), color in zip(conv.items(), ("tab:blue", "tab:red"), strict=False):
            rows = res["rows"]
            n = [r["n"] for r in rows]
            ref = res["reference"]
            ax1.fill_between(
                n,
                [r["ci_low"] / ref for r in rows],
                [r["ci_high"] / ref for r in rows],
                color=color,
                alpha=0.2,
            )
            ax1.plot(
                n,
                [r["snr"] / ref for r in rows],
                "o-",
                color=color,
                label=f"{name} (ref {'truth' if res['truth'] else 'N max'} = {ref:.3f})",
            )
            ax2.loglog(
                [r["wall_s"] for r in rows],
                [r["half_width_rel"] for r in rows],
                "o-",
                color=color,
                label=f"{name}, CI half-width",
            )
            # against its own last estimate, the last point of a reference run is 0 by definition
            scored = rows if res["truth"] is not None else rows[:-1]
            ax2.loglog(
                [r["wall_s"] for r in scored],
                [max(abs(r["error"]) / ref, 1e-5) for r in scored],
                "x--",
                color=color,
                label=f"{name}, |SNR − ref| / ref",
            )
        ax1.axhline(1.0, color="k", lw=0.8)
        ax1.set_xscale("log")
        ax1.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:,.0f}"))
        ax1.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax1.set_xticks([c for c in (1000, 2000, 5000, 10000, 20000, 30000) if c <= n[-1]])
        ax1.set_xlabel("images per class N")
        ax1.set_ylabel("SNR / reference (95% exact CI shaded)")
        ax1.legend(fontsize=8)
        ax2.set_xlabel(f"wall time of the streaming loop (s, CPU, {threads})")
        ax2.set_ylabel("fraction of the reference SNR")
        ax2.legend(fontsize=8)
        for ax in (ax1, ax2):
            ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        path = folder / "speed_vs_error_convergence.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


# ---------------------------------------------------------------------------------------------


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m torchstereo.bench speed-vs-error",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    p.add_argument("--quick", action="store_true", help="small sizes for a smoke run")
    p.add_argument(
        "--size", type=int, help="cube edge of the render/precision/convergence parts (32)"
    )
    p.add_argument("--snr-size", type=int, help="cube edge of the snr part (16)")
    p.add_argument("--n-images", type=int, help="images per class of the snr part (3000)")
    p.add_argument("--precision-images", type=int, help="images per class, precision part (5000)")
    p.add_argument("--convergence-images", type=int, help="largest N per class (30000)")
    p.add_argument("--batch", type=int, help="volumes per timed call of the render part (256)")
    p.add_argument("--repeats", type=int, help="timed repeats, median reported (3)")
    p.add_argument(
        "--call-budget",
        type=float,
        default=0.5,
        help="seconds per timed call above which a variant is timed on fewer volumes",
    )
    p.add_argument(
        "--min-time", type=float, help="seconds of calls per timed repeat of a variant (0.3)"
    )
    p.add_argument("--ks", type=int, nargs="+", help="samples per voxel (1 2 4 8)")
    p.add_argument("--beta", type=float, default=30.0, help="stereo angle in degrees")
    p.add_argument("--alpha", type=float, default=0.1, help="the small absorption opacity")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    p.add_argument("--figures", type=Path, default=None, help="folder for the PNG plots")
    args = p.parse_args(argv)
    defaults = QUICK if args.quick else FULL
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    for key in (
        "size",
        "snr_size",
        "n_images",
        "precision_images",
        "convergence_images",
        "batch",
        "repeats",
    ):
        if getattr(args, key) < 1:
            p.error(f"--{key.replace('_', '-')} must be >= 1, got {getattr(args, key)}")
    if args.min_time < 0 or args.call_budget <= 0:
        p.error("--min-time must be >= 0 and --call-budget > 0")
    if min(args.ks) < 1:
        p.error(f"--ks must be >= 1, got {args.ks}")
    if not 0.0 < args.alpha < 1.0:
        p.error(f"--alpha must be in (0, 1), got {args.alpha}")
    return args


def main(argv: list[str]) -> dict:
    """Run the selected parts; returns their rows (also printed as Markdown tables)."""
    args = _parse(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    header(f"speed versus error: {', '.join(args.parts)}{' (quick)' if args.quick else ''}")
    parts = {
        "render": render_part,
        "snr": snr_part,
        "precision": precision_part,
        "convergence": convergence_part,
    }
    results = {}
    for name in args.parts:
        start = time.perf_counter()
        results[name] = parts[name](args)
        print(f"[{name}: {time.perf_counter() - start:.1f} s]\n")
    if args.figures is not None:
        for path in plot(results, args.figures):
            print(f"wrote {path}")
    return results

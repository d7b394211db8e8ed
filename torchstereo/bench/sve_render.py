"""The ``render`` part of ``speed-vs-error``: views per second of every way of rendering and its
pixel error against the exact traversal; also the variants the ``snr`` part renders with."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import torch
from torch import Tensor

from torchstereo.bench._common import fmt, interleaved_medians, markdown, median_seconds, randn_rate
from torchstereo.render import Renderer, Rig
from torchstereo.volumes import Lumpy, WhiteNoise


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


#: Images of one method: for every variant, its images of each background's check volumes.
Images = dict[Variant, dict[str, Tensor]]


def render_part(args: argparse.Namespace) -> list[dict]:
    """Views/s and pixel errors against the exact traversal for every method × variant."""
    size = args.size
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    gen = torch.Generator().manual_seed(args.seed)
    volumes = torch.randn(args.batch, size, size, size, generator=gen)
    checks = _check_volumes(size, args.seed)
    print(f"baseline torch.randn: {randn_rate(size**3, args.batch):,.0f} volumes/s of {size}³")
    rows, largest_backend_gap = [], 0.0
    for label, method, alpha in methods(args.alpha):
        configs = variants(args.ks)
        renderers = [v.renderer(rig, method, alpha) for v in configs]
        images = {
            v: {name: r(g) for name, g in checks.items()}
            for v, r in zip(configs, renderers, strict=True)
        }
        largest_backend_gap = max(largest_backend_gap, _backend_gap(images))
        batches, rates = _rates(renderers, volumes, rig.n_cameras, args)
        rows += _rows(label, images, batches, rates)
    _print_table(rows, largest_backend_gap)
    return rows


def _check_volumes(size: int, seed: int) -> dict[str, Tensor]:
    """The 32 white-noise and 32 lumpy volumes every variant's pixel error is measured on."""
    index = torch.arange(32)
    return {
        "white": WhiteNoise(size=size).sample(index, seed, stream=2),
        "lumpy": Lumpy(size=size).sample(index, seed, stream=2),
    }


def _backend_gap(images: Images) -> float:
    """Largest |grid_sample − plan| pixel difference for the same interpolation and k."""
    gap = 0.0
    for v, by_name in images.items():
        if v.backend == "grid_sample":
            twin = images[Variant("plan", v.interpolation, v.k)]
            for name, image in by_name.items():
                gap = max(gap, float((image - twin[name]).abs().max()))
    return gap


def _timing_batch(renderer: Renderer, volumes: Tensor, budget_s: float) -> int:
    """Volumes per timed call: all of ``volumes`` unless a warm-up call on 8 predicts more than
    ``budget_s`` seconds, then as many as fit the budget (at least 8)."""
    pilot = min(8, len(volumes))
    seconds = median_seconds(lambda: renderer(volumes[:pilot]), repeats=1, warmup=1)
    fit = int(budget_s * pilot / max(seconds, 1e-9))
    return max(pilot, min(len(volumes), fit))


def _rates(
    renderers: list[Renderer], volumes: Tensor, n_cameras: int, args: argparse.Namespace
) -> tuple[list[int], list[float]]:
    """Volumes per timed call and views per second of each renderer."""
    # A variant whose batch would take longer than the budget (grid_sample with many
    # samples: 100× slower) is timed on fewer volumes; the rate is compute-bound there.
    batches = [_timing_batch(r, volumes, args.call_budget) for r in renderers]
    # Repeats interleaved across variants: a change of load hits all of them alike.
    calls = [lambda r=r, b=b: r(volumes[:b]) for r, b in zip(renderers, batches, strict=True)]
    seconds = interleaved_medians(calls, repeats=args.repeats, min_seconds=args.min_time)
    return batches, [b * n_cameras / s for b, s in zip(batches, seconds, strict=True)]


def _rows(label: str, images: Images, batches: list[int], rates: list[float]) -> list[dict]:
    """One row per variant of a method: its rate, ratio to the exact one and pixel errors."""
    exact = next(iter(images.values()))
    rows = []
    for (v, by_name), b, rate in zip(images.items(), batches, rates, strict=True):
        row = dict(
            method=label,
            backend=v.backend,
            interpolation=v.interpolation,
            k=None if v.exact else v.k,
            batch=b,
            views_per_s=rate,
            ratio=rate / rates[0],
        )
        for name, image in by_name.items():
            err = (image - exact[name]).abs()
            row[f"{name}_max"] = float(err.max())
            row[f"{name}_mean"] = float(err.mean())
            row[f"{name}_std"] = float(exact[name].std())
        rows.append(row)
    return rows


def _print_table(rows: list[dict], largest_backend_gap: float) -> None:
    print(
        f"pixel std of the exact MIP images: white {rows[0]['white_std']:.3g}, lumpy "
        f"{rows[0]['lumpy_std']:.3g} (data units); largest |grid_sample − plan| for the same "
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
            fmt(r["white_max"]),
            fmt(r["white_mean"]),
            fmt(r["lumpy_max"]),
            fmt(r["lumpy_mean"]),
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
    print(markdown(columns, table))

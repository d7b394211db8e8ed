"""The ``snr`` part of ``speed-vs-error``: the final SNR of the same images rendered by every
``plan`` variant and, where S is linear, the analytic SNR (a renderer's own error)."""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from torchstereo.bench._common import fmt, markdown
from torchstereo.bench.sve_pipeline import analytic_snr
from torchstereo.bench.sve_render import Variant, methods, variants
from torchstereo.render import Renderer, Rig
from torchstereo.stats import CovarianceAccumulator, snr_unknown_means
from torchstereo.volumes import Gaussian3D, GivenSignal, Lumpy, WhiteNoise

#: Images rendered per streaming step.
CHUNK = 500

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


@dataclass
class _Setup:
    """One method on one background: its signal, and a renderer and a pair of class
    accumulators (absent, present) per variant."""

    label: str
    signal: Tensor
    renderers: list[Renderer]
    accs: list[tuple[CovarianceAccumulator, CovarianceAccumulator]]


def snr_part(args: argparse.Namespace) -> list[dict]:
    """Unknown-means SNR of the same images through every ``plan`` variant; analytic if linear."""
    size, n_images = args.snr_size, args.n_images
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    p = 2 * size * size
    configs = variants(args.ks, backends=("plan",))
    backgrounds = {"white": WhiteNoise(size=size), "lumpy": Lumpy(size=size)}
    rows = []
    for bg_name, background in backgrounds.items():
        setups = [_setup(bg_name, m, rig, configs, size) for m in methods(args.alpha)]
        start = time.perf_counter()
        _accumulate(setups, background, n_images, args.seed)
        rows += _rows(bg_name, background, configs, setups, size)
        print(f"snr part, {bg_name}: {time.perf_counter() - start:.1f} s")
    _print_table(rows, size, p, args.beta, n_images)
    return rows


def _signal(background: str, method: str, alpha: float, size: int) -> Tensor:
    key = "front" if method == "absorption" and alpha == 1.0 else method
    center = (size - 2.0, (size - 1) / 2, (size - 1) / 2) if key == "front" else None
    amplitude = SNR_AMPLITUDE[(background, key)]
    return Gaussian3D(size=size, variance=3.0, amplitude=amplitude, center=center).volume()


def _setup(
    bg_name: str, method: tuple[str, str, float], rig: Rig, configs: list[Variant], size: int
) -> _Setup:
    label, name, alpha = method
    p = rig.n_cameras * size * size
    return _Setup(
        label=label,
        signal=_signal(bg_name, name, alpha, size),
        renderers=[v.renderer(rig, name, alpha) for v in configs],
        accs=[(CovarianceAccumulator(p), CovarianceAccumulator(p)) for _ in configs],
    )


def _accumulate(setups: list[_Setup], background, n_images: int, seed: int) -> None:
    """Stream ``n_images`` per class through every setup: each renderer sees the same volumes."""
    for first in range(0, n_images, CHUNK):
        index = torch.arange(first, min(first + CHUNK, n_images))
        absent = background.sample(index, seed, stream=0)
        present = background.sample(index, seed, stream=1)
        for setup in setups:
            scene = present + setup.signal
            for r, (acc_absent, acc_present) in zip(setup.renderers, setup.accs, strict=True):
                acc_absent.update(r(absent).reshape(len(index), -1))
                acc_present.update(r(scene).reshape(len(index), -1))


def _rows(
    bg_name: str, background, configs: list[Variant], setups: list[_Setup], size: int
) -> list[dict]:
    """Estimated and (linear S, analytic covariance) analytic SNR of every setup × variant,
    each also as a difference from the exact variant's."""
    covariance = None  # the background's, computed once, for the first linear method
    rows = []
    for setup in setups:
        estimates = [snr_unknown_means(*pair) for pair in setup.accs]
        analytic = [None] * len(configs)
        if setup.renderers[0].is_linear and background.has_analytic_covariance:
            if covariance is None:
                covariance = background.covariance(torch.arange(size**3))
            signal = GivenSignal(setup.signal)
            analytic = [analytic_snr(r, background, signal, covariance) for r in setup.renderers]
        for v, est, ana in zip(configs, estimates, analytic, strict=True):
            rows.append(
                dict(
                    background=bg_name,
                    method=setup.label,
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
    return rows


def _print_table(rows: list[dict], size: int, p: int, beta: float, n_images: int) -> None:
    print(
        f"Stereo_V-style SNR at {size}³ → 2 × {size}² (p = {p}), β = {beta:g}°, "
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
            fmt(r["analytic"], ".3f"),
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
    print(markdown(columns, table))

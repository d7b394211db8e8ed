"""The ``precision`` part of ``speed-vs-error``: what float32 and naive E[xxᵀ] − E[x]E[x]ᵀ
accumulation cost in covariance and SNR error on display-scale Stereo_V images, against the
project's float64 Chan updates."""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch
from torch import Tensor

from torchstereo.bench._common import fmt, markdown
from torchstereo.render import Renderer, Rig
from torchstereo.stats import CovarianceAccumulator, Moments, batch_moments, snr_unknown_means
from torchstereo.volumes import Gaussian3D, Lumpy, WhiteNoise, display_to_data

#: The paper's display shift (section 3): data N(0, 1) are shown as N(128, 32) gray levels.
DISPLAY_OFFSET = 128.0
DISPLAY_SCALE = 32.0


def chan_update32(state: Moments | None, x: Tensor) -> Moments:
    """The project's streaming Chan update carried out entirely in float32 (full GEMM)."""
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
    """Raw sums (n, Σx, Σxxᵀ) in ``dtype``: the E[xxᵀ] − E[x]E[x]ᵀ accumulation that the project
    avoids."""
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
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    renderer = Renderer(rig=rig, method="mip")
    signal = Gaussian3D(size=size, variance=3.0, amplitude=display_to_data(0.07)).volume()
    all_rows = []
    for bg_name, background in (("white", WhiteNoise(size=size)), ("lumpy", Lumpy(size=size))):
        data = {
            stream: _display_images(background, renderer, signal if stream else None, args, batch)
            for stream in (0, 1)
        }
        start = time.perf_counter()
        rows, snr_ref = _precision_rows(data, batch)
        print(
            f"precision, {bg_name}: accumulated and estimated in "
            f"{time.perf_counter() - start:.1f} s"
        )
        std = float(data[0].std(dim=0).mean())
        print(
            f"precision, {bg_name}: {n_images} + {n_images} Stereo_V images (exact MIP, {size}³, "
            f"β = {args.beta:g}°, a′ = 0.07), p = {2 * size * size}, display scale "
            f"{DISPLAY_OFFSET:g} + {DISPLAY_SCALE:g}·g′ (pixel std {std:.3g} gray levels), "
            f"batches of {batch}; reference: two-pass float64, SNR {snr_ref.snr:.4f} "
            f"(rank {snr_ref.rank})"
        )
        _print_table(rows)
        for r in rows:
            r.update(background=bg_name, snr_ref=snr_ref.snr, pixel_std=std)
        all_rows += rows
    return all_rows


def _display_images(
    background, renderer: Renderer, signal: Tensor | None, args: argparse.Namespace, batch: int
) -> Tensor:
    """``(N, p)`` float32 display-scale images of one class (stream 1 if ``signal`` is given,
    with it added, else stream 0): the values every accumulation method sees."""
    n_images, stream = args.precision_images, 0 if signal is None else 1
    chunks = []
    for first in range(0, n_images, batch):
        index = torch.arange(first, min(first + batch, n_images))
        volumes = background.sample(index, args.seed, stream=stream)
        views = renderer(volumes if signal is None else volumes + signal)
        chunks.append(DISPLAY_OFFSET + DISPLAY_SCALE * views.reshape(len(index), -1))
    return torch.cat(chunks)


def _print_table(rows: list[dict]) -> None:
    table = [
        [
            r["accumulator"],
            fmt(r["cov_rel_error"], ".2e"),
            fmt(r["diag_rel_error"], ".2e"),
            fmt(r["snr"], ".4f") if not r["refused"] else f"refused: {r['refused']}",
            fmt(r["snr_error"], "+.1e"),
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
    print(markdown(columns, table))

"""The ``clustered`` part of ``speed-vs-error``: clustered lumpy volumes per second against their
error, for each way of evaluating the blob sum, next to the raw ``torch.randn`` rate.

Settings: the direct float64 sum :func:`~torchstereo.volumes.clustered.blobs_reference` (the
reference), :meth:`~torchstereo.volumes.ClusteredLumpy.evaluate` with every blob at every voxel
(float32, the default) and with the |r|^β tail cut at a radius R (``tail_radius``: a blob left
out of each slab of 8 z-planes farther than R from it along z). Errors are the largest and mean
absolute difference from the reference on the same ``CHECK_VOLUMES`` volumes (defaults of
:class:`~torchstereo.volumes.ClusteredLumpy` at ``--size``³, seed ``--seed``, stream 0), divided
by the field's standard deviation (pooled over the next ``STD_VOLUMES`` volumes); beside them the
a-priori bound (float32 round-off, :meth:`~torchstereo.volumes.ClusteredLumpy.rounding_bound`,
plus the cut tail, :meth:`~torchstereo.volumes.ClusteredLumpy.tail_bound`). Rates: volumes per
second of drawing and evaluating ``CALL_VOLUMES`` volumes per call (CPU threads as in
``sample``), interleaved with raw ``torch.randn`` volumes of the same size in the same process
(medians over ``--repeats`` rounds of ``--min-time`` seconds each); the reference on one volume.

Target (issue #16): >= 0.25 × the randn rate with a largest error <= 1e-4 of the field's
standard deviation. ``--figures DIR`` also writes the rows to ``speed_vs_error_clustered.csv``.
"""

from __future__ import annotations

import argparse
import csv
import time

import torch

from torchstereo.bench._common import fmt, interleaved_medians, markdown
from torchstereo.volumes import ClusteredLumpy
from torchstereo.volumes._parallel import volume_threads
from torchstereo.volumes.clustered import TAIL_SLAB
from torchstereo.volumes.random import volume_generators

#: Volumes compared with the reference (each costs seconds of float64 at 32³); ``--quick``: 2.
CHECK_VOLUMES = 4
#: Volumes whose pooled standard deviation scales the errors; ``--quick``: 8.
STD_VOLUMES = 32
#: Volumes per timed call of a setting (at most ``--batch``).
CALL_VOLUMES = 8
#: Tail radii R (voxels) of the cut settings.
TAIL_RADII = (8.0, 16.0, 32.0)
#: The targets: rate against raw randn, and largest error against the field's std.
TARGET_RATIO = 0.25
TARGET_ERROR = 1e-4


def clustered_part(args: argparse.Namespace) -> list[dict]:
    """Error against ``blobs_reference`` and volumes/s of every setting (Markdown table)."""
    size, seed = args.size, args.seed
    n_check, n_std = (2, 8) if args.quick else (CHECK_VOLUMES, STD_VOLUMES)
    texture = ClusteredLumpy(size=size)
    check = [texture.draw_blobs(g) for g in volume_generators(seed, 0, range(n_check))]
    start = time.perf_counter()
    reference = torch.stack([_reference(texture, p, r) for p, r in check])
    reference_rate = n_check / (time.perf_counter() - start)
    pooled = texture.sample(range(n_check, n_check + n_std), seed)
    std = float(pooled.double().std())
    n_blobs = max(p.shape[0] for p, _ in check)
    rounding = texture.rounding_bound(n_blobs, float(reference.abs().max()))

    settings = [("float32, every blob (default)", None)]
    settings += [(f"float32, tail cut at R = {r:g}", r) for r in TAIL_RADII]
    batch = min(CALL_VOLUMES, args.batch)
    randn_batch = max(args.batch, 64)
    randn_out = torch.empty(randn_batch, size**3)
    counter = iter(range(1, 10**9))

    def timed(tail_radius):
        def call() -> None:
            first = next(counter) * batch
            _draw_and_evaluate(texture, seed, range(first, first + batch), tail_radius)

        return call

    seconds = interleaved_medians(
        [lambda: torch.randn(randn_batch, size**3, out=randn_out)]
        + [timed(r) for _, r in settings],
        repeats=args.repeats,
        min_seconds=args.min_time,
    )
    randn_rate = randn_batch / seconds[0]
    rows = [_row("float64 direct sum (blobs_reference)", None, 0.0, 0.0, 0.0, reference_rate)]
    for (label, tail_radius), s in zip(settings, seconds[1:], strict=True):
        volumes = texture.evaluate(check, tail_radius=tail_radius).double()
        error = (volumes - reference).abs()
        bound = rounding
        if tail_radius is not None:
            bound += texture.tail_bound(n_blobs, tail_radius)
        rows.append(
            _row(label, tail_radius, float(error.max()), float(error.mean()), bound, batch / s)
        )
    for row in rows:
        row.update(
            size=size,
            std=std,
            randn_per_s=randn_rate,
            ratio=row["volumes_per_s"] / randn_rate,
            max_error_std=row["max_error"] / std,
            mean_error_std=row["mean_error"] / std,
            bound_std=row["bound"] / std,
        )
        row["meets"] = row["max_error_std"] <= TARGET_ERROR and row["ratio"] >= TARGET_RATIO
    _print(rows, texture, std, n_blobs, n_check)
    if args.figures is not None:
        _write_csv(rows, args.figures / "speed_vs_error_clustered.csv")
    return rows


def _reference(texture: ClusteredLumpy, positions, rotations) -> torch.Tensor:
    return texture.reference(positions, rotations)


def _draw_and_evaluate(texture: ClusteredLumpy, seed: int, indices, tail_radius) -> torch.Tensor:
    """What ``sample`` does (volume threads, one generator per volume), with ``tail_radius``."""
    generators = volume_generators(seed, 0, indices)
    with volume_threads():
        blobs = [texture.draw_blobs(g) for g in generators]
        return texture.evaluate(blobs, tail_radius=tail_radius)


def _row(label, tail_radius, max_error, mean_error, bound, rate) -> dict:
    return dict(
        setting=label,
        tail_radius=tail_radius,
        max_error=max_error,
        mean_error=mean_error,
        bound=bound,
        volumes_per_s=rate,
    )


def _print(
    rows: list[dict], texture: ClusteredLumpy, std: float, n_blobs: int, n_check: int
) -> None:
    depth, height, width = texture.shape
    print(
        f"clustered lumpy {depth}×{height}×{width} (defaults: {texture.expected_clusters:.1f} "
        f"clusters, {texture.expected_clusters * texture.n_bar:.0f} blobs per volume on average; "
        f"up to {n_blobs} in the {n_check} checked), field std {std:.3g}; raw randn "
        f"{rows[0]['randn_per_s']:,.0f} volumes/s; tail slabs of {TAIL_SLAB} planes"
    )
    table = [
        [
            r["setting"],
            fmt(r["max_error_std"], ".2e"),
            fmt(r["mean_error_std"], ".2e"),
            fmt(r["bound_std"], ".2e"),
            f"{r['volumes_per_s']:,.2f}",
            f"{r['ratio']:.4f}",
            "yes" if r["meets"] else "no",
        ]
        for r in rows
    ]
    columns = [
        "setting",
        "max |error| / std",
        "mean |error| / std",
        "bound / std",
        "volumes/s",
        "× randn",
        f"meets (≤ {TARGET_ERROR:g}·std, ≥ {TARGET_RATIO:g}× randn)",
    ]
    print(markdown(columns, table))
    accurate = [r for r in rows[1:] if r["max_error_std"] <= TARGET_ERROR]
    if accurate:
        best = max(accurate, key=lambda r: r["volumes_per_s"])
        print(f"fastest setting within {TARGET_ERROR:g}·std: {best['setting']}")


def _write_csv(rows: list[dict], path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")

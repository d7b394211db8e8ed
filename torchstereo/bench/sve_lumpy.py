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
With ``--compiled``, where ``torch.compile`` builds CPU kernels, one more setting fuses the
whole blob sum of a volume into one compiled pass
(:func:`~torchstereo.bench._compiled.compiled_blob_sum`; its compile time is printed); elsewhere
a line says why it was not measured.

With ``--far-field``, a second table measures the near/far split that interpolates distant
blobs: per block of ``FAR_BLOCK``³ voxels, the blobs within ``r`` voxels of the block are summed
at its voxels and the others at n³ Chebyshev nodes of the block, interpolated to its voxels by
tensor-product Lagrange polynomials (:func:`far_field_split`, in float64, so that the error is
the split's alone). Its columns are the error against the reference and the blob–point
evaluations relative to every blob at every voxel, the most such a split could save; it is not
timed.

Target (issue #16): >= 0.25 × the randn rate with a largest error <= 1e-4 of the field's
standard deviation. ``--figures DIR`` also writes the rows to ``speed_vs_error_clustered.csv``.
"""

from __future__ import annotations

import argparse
import csv
import math
import time

import torch

from torchstereo.bench._common import fmt, interleaved_medians, markdown
from torchstereo.random import volume_generators
from torchstereo.volumes import ClusteredLumpy
from torchstereo.volumes._grid import axis_centres
from torchstereo.volumes._parallel import volume_threads
from torchstereo.volumes.clustered import TAIL_SLAB, blob_sum_at

#: Volumes compared with the reference (each costs seconds of float64 at 32³); ``--quick``: 2.
CHECK_VOLUMES = 4
#: Volumes whose pooled standard deviation scales the errors; ``--quick``: 8.
STD_VOLUMES = 32
#: Volumes per timed call of a setting (at most ``--batch``).
CALL_VOLUMES = 8
#: Tail radii R (voxels) of the cut settings.
TAIL_RADII = (8.0, 16.0, 32.0)
#: Block edge (voxels) and the (Chebyshev nodes per axis, near radius in voxels) settings of
#: the far-field table (``--far-field``).
FAR_BLOCK = 8
FAR_SETTINGS = ((6, 8.0), (6, 12.0), (7, 12.0), (8, 12.0))
#: The setting whose blob sum is one kernel fused by ``torch.compile``.
COMPILED_SETTING = "float32, every blob, fused by torch.compile"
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
    fused, compile_note = _fused_evaluation(texture, check) if args.compiled else (None, "")
    if fused is not None:
        settings.append((COMPILED_SETTING, fused))
    batch = min(CALL_VOLUMES, args.batch)
    randn_batch = max(args.batch, 64)
    randn_out = torch.empty(randn_batch, size**3)
    counter = iter(range(1, 10**9))

    def timed(how):
        def call() -> None:
            first = next(counter) * batch
            _draw_and_evaluate(texture, seed, range(first, first + batch), how)

        return call

    seconds = interleaved_medians(
        [lambda: torch.randn(randn_batch, size**3, out=randn_out)]
        + [timed(r) for _, r in settings],
        repeats=args.repeats,
        min_seconds=args.min_time,
    )
    randn_rate = randn_batch / seconds[0]
    rows = [_row("float64 direct sum (blobs_reference)", None, 0.0, 0.0, 0.0, reference_rate)]
    for (label, how), s in zip(settings, seconds[1:], strict=True):
        tail_radius = how if not callable(how) else None
        volumes = how(check) if callable(how) else texture.evaluate(check, tail_radius=how)
        error = (volumes.double() - reference).abs()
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
    if compile_note:
        print(compile_note)
    if args.figures is not None:
        _write_csv(rows, args.figures / "speed_vs_error_clustered.csv")
    if args.far_field:
        far = _far_field_rows(texture, check, reference, std)
        if args.figures is not None:
            _write_csv(far, args.figures / "speed_vs_error_clustered_far_field.csv")
        rows = rows + far
    return rows


def far_field_split(
    texture: ClusteredLumpy,
    positions: torch.Tensor,
    rotations: torch.Tensor,
    *,
    nodes: int,
    near_radius: float,
    block: int = FAR_BLOCK,
) -> tuple[torch.Tensor, int]:
    """One volume by the block near/far split, float64 ``(D, H, W)``, and its number of
    blob–point evaluations.

    Each block of at most ``block`` voxels per axis gets the blobs whose centre lies within
    ``near_radius`` of the block (its voxels' unit cubes) at its voxels, and the sum of the
    other blobs at ``nodes``³ Chebyshev points of the first kind spanning the block,
    interpolated to its voxel centres by the tensor product of the Lagrange polynomials through
    those points.
    """
    shape = texture.shape
    blob = dict(lengths=texture.lengths, alpha=texture.alpha, beta=texture.beta)
    positions = positions.to(torch.float64)
    out = torch.zeros(shape, dtype=torch.float64)
    starts = [range(0, n, block) for n in shape]
    centres = [axis_centres(n) for n in shape]
    evaluations = 0
    for z0 in starts[0]:
        for y0 in starts[1]:
            for x0 in starts[2]:
                axes = [
                    c[first : first + block] for c, first in zip(centres, (z0, y0, x0), strict=True)
                ]
                lo = torch.stack([a[0] for a in axes]) - 0.5
                hi = torch.stack([a[-1] for a in axes]) + 0.5
                gap = torch.maximum(lo - positions, positions - hi).clamp_min(0).norm(dim=1)
                near = gap < near_radius
                sizes = [a.numel() for a in axes]
                value = blob_sum_at(_tensor_points(axes), positions[near], rotations[near], **blob)
                value = value.view(sizes)
                if bool((~near).any()):
                    knots = [_chebyshev(nodes, float(a[0]) - 0.5, float(a[-1]) + 0.5) for a in axes]
                    far = blob_sum_at(
                        _tensor_points(knots), positions[~near], rotations[~near], **blob
                    )
                    weights = [_lagrange(a, k) for a, k in zip(axes, knots, strict=True)]
                    value += torch.einsum(
                        "ia,jb,kc,abc->ijk", *weights, far.view(nodes, nodes, nodes)
                    )
                out[z0 : z0 + sizes[0], y0 : y0 + sizes[1], x0 : x0 + sizes[2]] = value
                evaluations += int(near.sum()) * math.prod(sizes) + int((~near).sum()) * nodes**3
    return texture.amplitude * out, evaluations


def _tensor_points(axes: list[torch.Tensor]) -> torch.Tensor:
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)


def _chebyshev(n: int, lo: float, hi: float) -> torch.Tensor:
    k = torch.arange(n, dtype=torch.float64)
    return (lo + hi) / 2 + (hi - lo) / 2 * torch.cos((2 * k + 1) * math.pi / (2 * n))


def _lagrange(x: torch.Tensor, knots: torch.Tensor) -> torch.Tensor:
    """``(len(x), len(knots))``: the Lagrange polynomials through ``knots`` at ``x``."""
    diff = x[:, None, None] - knots[None, None, :]  # (x, basis j, factor m)
    gaps = knots[:, None] - knots[None, :]
    ratio = diff / torch.where(gaps == 0, 1.0, gaps)[None]
    eye = torch.eye(knots.numel(), dtype=torch.bool)[None]
    return torch.where(eye, 1.0, ratio).prod(dim=2)


def _far_field_rows(texture: ClusteredLumpy, check, reference: torch.Tensor, std: float) -> list:
    """Error and blob–point evaluations of each far-field setting on the checked volumes."""
    direct = sum(p.shape[0] for p, _ in check) * texture.numel
    rows = []
    for nodes, radius in FAR_SETTINGS:
        volumes, evaluations = [], 0
        for positions, rotations in check:
            volume, count = far_field_split(
                texture, positions, rotations, nodes=nodes, near_radius=radius
            )
            volumes.append(volume)
            evaluations += count
        error = (torch.stack(volumes) - reference).abs()
        rows.append(
            dict(
                setting=f"{nodes}³ far-field nodes per {FAR_BLOCK}³ block, near r < {radius:g}",
                nodes=nodes,
                near_radius=radius,
                block=FAR_BLOCK,
                max_error_std=float(error.max()) / std,
                mean_error_std=float(error.mean()) / std,
                work=evaluations / direct,
                meets_error=float(error.max()) / std <= TARGET_ERROR,
            )
        )
    table = [
        [
            r["setting"],
            fmt(r["max_error_std"], ".2e"),
            fmt(r["mean_error_std"], ".2e"),
            f"{r['work']:.3f}",
            "yes" if r["meets_error"] else "no",
        ]
        for r in rows
    ]
    columns = [
        "far-field setting (float64)",
        "max |error| / std",
        "mean |error| / std",
        "evaluations / every blob",
        f"error ≤ {TARGET_ERROR:g}·std",
    ]
    print(markdown(columns, table))
    return rows


def _reference(texture: ClusteredLumpy, positions, rotations) -> torch.Tensor:
    return texture.reference(positions, rotations)


def _draw_and_evaluate(texture: ClusteredLumpy, seed: int, indices, how) -> torch.Tensor:
    """What ``sample`` does (volume threads, one generator per volume), with ``how``: a tail
    radius (or ``None``) for ``evaluate``, or a fused evaluation (its kernel's own threads)."""
    generators = volume_generators(seed, 0, indices)
    if callable(how):
        return how([texture.draw_blobs(g) for g in generators])
    with volume_threads():
        blobs = [texture.draw_blobs(g) for g in generators]
        return texture.evaluate(blobs, tail_radius=how)


def _fused_evaluation(texture: ClusteredLumpy, check) -> tuple[object | None, str]:
    """The compiled blob sum, warmed on the checked volumes, and a line saying what it cost
    to compile; ``(None, why not)`` where ``torch.compile`` cannot build a kernel."""
    from torchstereo.bench._compiled import compile_problem, compiled_blob_sum, first_call

    problem = compile_problem()
    if problem is not None:
        return None, f"{COMPILED_SETTING}: NOT MEASURED ({problem})"
    fused = compiled_blob_sum(texture)
    seconds, failure = first_call(fused, check)
    if failure is not None:
        return None, f"{COMPILED_SETTING}: NOT MEASURED ({failure})"
    return fused, (
        f"{COMPILED_SETTING}: first call {seconds:.1f} s (compiling, or loading from torch's "
        f"cache; {torch.get_num_threads()} thread(s) in the kernel)"
    )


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

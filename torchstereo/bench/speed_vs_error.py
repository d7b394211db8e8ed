"""``python -m torchstereo.bench speed-vs-error``: what each shortcut costs in error, and what
each image buys in precision.

Five parts (``--parts``, all by default), each printed as a Markdown table:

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

``clustered``
    Clustered lumpy volumes per second (defaults, ``--size``³) against the largest and mean
    error relative to the direct float64 blob sum, divided by the field's standard deviation:
    the float32 evaluation with every blob, and with the |r|^β tail cut at radii R, next to
    the raw ``torch.randn`` rate of the same process (:mod:`torchstereo.bench.sve_lumpy`);
    with ``--compiled`` also the blob sum fused by ``torch.compile``, and with ``--far-field``
    the error of interpolating distant blobs from nodes per block (not timed).

``--quick`` shrinks every size for a smoke run; ``--figures DIR`` writes the plots
``speed_vs_error.png`` and ``speed_vs_error_convergence.png``, every measured row with the
settings they were measured with as ``speed_vs_error.json`` (and the clustered rows as
``speed_vs_error_clustered.csv``). ``--replot DIR/speed_vs_error.json`` redraws the plots from
those rows without measuring again.
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import torch

from torchstereo.bench._common import header, plain
from torchstereo.bench.sve_convergence import convergence_part
from torchstereo.bench.sve_lumpy import clustered_part
from torchstereo.bench.sve_plot import plot
from torchstereo.bench.sve_precision import precision_part
from torchstereo.bench.sve_render import render_part
from torchstereo.bench.sve_snr import snr_part

#: The parts by their --parts name, each in a module of its own (sve_<name>).
PARTS = {
    "render": render_part,
    "snr": snr_part,
    "precision": precision_part,
    "convergence": convergence_part,
    "clustered": clustered_part,
}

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


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m torchstereo.bench speed-vs-error",
        description=plain(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=list(PARTS))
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
    p.add_argument(
        "--compiled",
        action="store_true",
        help="clustered part: also time the blob sum fused by torch.compile (needs a C++ compiler)",
    )
    p.add_argument(
        "--far-field",
        action="store_true",
        help="clustered part: also measure the error of interpolating distant blobs per block",
    )
    p.add_argument(
        "--replot",
        type=Path,
        default=None,
        metavar="JSON",
        help="redraw the plots from the rows a --figures run saved (into --figures, by "
        "default the JSON file's folder), measuring nothing",
    )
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


#: The file of ``--figures DIR`` that keeps every row and the settings that made them.
ROWS_FILE = "speed_vs_error.json"


def main(argv: list[str]) -> dict:
    """Run the selected parts; returns their rows (also printed as Markdown tables) and, under
    ``"setup"``, the settings they were measured with."""
    args = _parse(argv)
    if args.replot is not None:
        return _replot(args.replot, args.figures)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    header(f"speed versus error: {', '.join(args.parts)}{' (quick)' if args.quick else ''}")
    results: dict = {"setup": _setup(args)}
    for name in args.parts:
        start = time.perf_counter()
        results[name] = PARTS[name](args)
        print(f"[{name}: {time.perf_counter() - start:.1f} s]\n")
    if args.figures is not None:
        args.figures.mkdir(parents=True, exist_ok=True)
        rows_path = args.figures / ROWS_FILE
        rows_path.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {rows_path}")
        for path in plot(results, args.figures):
            print(f"wrote {path}")
    return results


#: The options a saved run records beside its rows (``"setup"`` of ``speed_vs_error.json``).
SETUP_OPTIONS = (
    "parts",
    "quick",
    "size",
    "snr_size",
    "beta",
    "alpha",
    "batch",
    "ks",
    "repeats",
    "seed",
    "compiled",
    "far_field",
)


def _setup(args: argparse.Namespace) -> dict:
    """What the figures' titles and a later reader need to know about the measurement."""
    setup = {key: getattr(args, key) for key in SETUP_OPTIONS}
    return setup | dict(
        threads=torch.get_num_threads(),
        torch=torch.__version__,
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    )


def _replot(rows_path: Path, folder: Path | None) -> dict:
    """Redraw the figures of a saved ``--figures`` run."""
    try:
        results = json.loads(rows_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise SystemExit(f"--replot: cannot read {rows_path}: {err}") from None
    if not isinstance(results, dict) or "setup" not in results:
        raise SystemExit(f"--replot: {rows_path} is not a file written by --figures")
    for path in plot(results, rows_path.parent if folder is None else folder):
        print(f"wrote {path}")
    return results

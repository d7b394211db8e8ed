"""``python -m torchstereo.bench e2e``: the paper's Stereo_V configuration end to end.

Runs ``python -m torchstereo experiment=stereo_v_{white,lumpy}`` (30,000 + 30,000 stereo pairs of
32³ volumes, β = 30°, p = 2048 by default) in a child process, ``--repeats`` times each, and
prints the median wall time, images per second, the per-stage split and the child's peak
resident memory. Beside each run, this process measures the floor of the same job on the same
machine: ``torch.randn`` for every volume and the float64 XᵀX of every data vector. The ratio of
the median wall time to the median floor is what to compare between versions, since a shared
machine's speed changes from minute to minute.

With ``--interval-cost`` it measures instead what the valid interval costs: the same job with
its default interval (the readout sample kept, the decision variables' moments measured) and
without it (``estimator.interval=exact estimator.interval_sample=0``), the two alternating,
``--repeats`` runs each, and prints the ratio of the median wall times (target ≤ 1.15 for the
main job; with ``--experiment fig10``, the whole grid with its paired gain intervals, ≤ 1.5).

It also compares the renderer inside the loop with the renderer alone: the views of the last
run divided by its ``render_s`` (which includes adding the signal to the signal-present
volumes), against the same renderer timed here on batches of the run's ``batch_size``
white-noise volumes (median of ``--repeats`` loops of at least 0.5 s), right after the run,
with the loop's threading (:func:`torchstereo.observer.render_batch`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchstereo.bench._common import header, timed_call


def _run_child(args: list[str]) -> tuple[float, float, int, str]:
    """Wall seconds, peak RSS (MB) and exit code of ``python -m torchstereo args``."""
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "torchstereo", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    peak_mb = usage.ru_maxrss / 1024  # kilobytes on Linux
    return wall, peak_mb, proc.returncode, output


def floor_seconds(n_volumes: int, p: int = 2048, numel: int = 32**3, chunk: int = 500) -> float:
    """Seconds of the job's unavoidable arithmetic: randn for ``n_volumes`` volumes of
    ``numel`` values, then the float64 scatter XᵀX of ``n_volumes`` vectors of length ``p``."""
    volumes = torch.empty(chunk, numel)
    vectors = torch.empty(chunk, p, dtype=torch.float64)
    scatter = torch.zeros(p, p, dtype=torch.float64)
    start = time.perf_counter()
    for first in range(0, n_volumes, chunk):
        rows = min(chunk, n_volumes - first)
        torch.randn(rows, numel, out=volumes[:rows])
        torch.randn(rows, p, out=vectors[:rows], dtype=torch.float64)
        scatter.addmm_(vectors[:rows].T, vectors[:rows])
    return time.perf_counter() - start


def _arguments(options: argparse.Namespace, background: str, run_dir: Path) -> list[str]:
    experiment = getattr(options, "experiment", None)
    job = [f"experiment={experiment}", f"background={background}"] if experiment else []
    return [
        *(job or [f"experiment=stereo_v_{background}"]),
        f"n_images={options.n_images}",
        f"render.beta={options.beta}",
        f"fabric.accelerator={options.device}",
        "progress=false",
        "tensorboard=false",
        f"hydra.run.dir={run_dir}",
        *options.overrides,
    ]


def _one_background(options: argparse.Namespace, background: str, tmp: Path) -> None:
    from torchstereo.io.results import read_results

    images = 2 * options.n_images
    walls, floors, peaks = [], [], []
    for repeat in range(options.repeats):
        run_dir = tmp / f"{background}{repeat}"
        floors.append(floor_seconds(images))
        wall, peak_mb, code, output = _run_child(_arguments(options, background, run_dir))
        if code != 0:
            print(output)
            raise SystemExit(f"{background}: run failed with exit code {code}")
        walls.append(wall)
        peaks.append(peak_mb)
    data = read_results(run_dir / "results.h5", datasets=False)
    timing, snr = data["timing"], data["snr"]
    stages = ", ".join(
        f"{key[:-2]} {timing[key]:.1f} s"
        for key in ("generate_s", "render_s", "display_s", "accumulate_s", "estimate_s")
        if key in timing
    )
    wall, floor = statistics.median(walls), statistics.median(floors)
    from omegaconf import OmegaConf

    config = OmegaConf.create(data["attrs"]["config"])
    in_loop = images * int(config.render.n_cameras) / timing["render_s"]
    alone = isolated_render_rate(config, options.repeats)
    print(
        f"{background:>6}: {images:,} images in {wall:6.1f} s wall (median of {len(walls)}: "
        f"{', '.join(f'{w:.1f}' for w in walls)}), {images / wall:,.0f} images/s, "
        f"{wall / floor:.2f}× the floor of {floor:.1f} s; last run: "
        f"{timing['total_s']:.1f} s in the loop ({stages}), peak RSS {max(peaks):,.0f} MB; "
        f"SNR {snr['snr']:.4f} [{snr['ci_low']:.4f}, {snr['ci_high']:.4f}]"
    )
    print(
        f"{'':>6}  render in the loop {in_loop:,.0f} views/s, alone {alone:,.0f} views/s: "
        f"{in_loop / alone:.0%} (target >= 80%)"
    )


#: The overrides that run a job without the valid interval's sample (the exact interval only).
WITHOUT_INTERVAL = ["estimator.interval=exact", "estimator.interval_sample=0"]


def interval_cost(options: argparse.Namespace, background: str, tmp: Path) -> float:
    """Median wall time with the default interval over the median without it (alternating
    runs in this process's children); prints both and the ratio."""
    walls: dict[str, list[float]] = {"with": [], "without": []}
    for repeat in range(options.repeats):
        for name, extra in (("with", []), ("without", WITHOUT_INTERVAL)):
            run_dir = tmp / f"{background}-{name}{repeat}"
            args = [*_arguments(options, background, run_dir), *extra]
            wall, _, code, output = _run_child(args)
            if code != 0:
                print(output)
                raise SystemExit(f"{background} ({name} the interval): exit code {code}")
            walls[name].append(wall)
    ratio = statistics.median(walls["with"]) / statistics.median(walls["without"])
    listed = {k: ", ".join(f"{w:.1f}" for w in v) for k, v in walls.items()}
    target = 1.5 if getattr(options, "experiment", None) else 1.15  # a grid: its paired gains
    print(
        f"{background:>6}: with the valid interval {statistics.median(walls['with']):.1f} s "
        f"({listed['with']}), without {statistics.median(walls['without']):.1f} s "
        f"({listed['without']}): {ratio:.3f}× (target <= {target:g})"
    )
    return ratio


def isolated_render_rate(cfg, repeats: int) -> float:
    """Views per second of the run's renderer (``cfg``, its resolved configuration) alone, on
    batches of its ``batch_size`` white-noise volumes."""
    from hydra.utils import instantiate

    from torchstereo.observer import render_batch

    renderer = instantiate(cfg.render)
    volumes = torch.randn(int(cfg.batch_size), *renderer.rig.volume_shape)
    render_batch(renderer, volumes)  # warm-up: first-touch pages, lazily built buffers
    seconds = statistics.median(
        timed_call(lambda: render_batch(renderer, volumes), 0.5) for _ in range(max(1, repeats))
    )
    return volumes.shape[0] * renderer.rig.n_cameras / seconds


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchstereo.bench e2e")
    parser.add_argument("--n-images", type=int, default=30000, help="images per class")
    parser.add_argument("--beta", type=float, default=30.0)
    parser.add_argument("--backgrounds", nargs="+", default=["white", "lumpy"])
    parser.add_argument("--device", default="auto", help="fabric accelerator (auto, cpu, gpu)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per background (median)")
    parser.add_argument(
        "--experiment",
        default=None,
        help="another experiment on each background (e.g. fig10: the whole grid)",
    )
    parser.add_argument(
        "--interval-cost",
        action="store_true",
        help="time the job with and without its valid interval instead",
    )
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides")
    options = parser.parse_args(argv)

    header("end to end: Stereo_V, 32³, p = 2048")
    with tempfile.TemporaryDirectory() as tmp:
        for background in options.backgrounds:
            if options.interval_cost:
                interval_cost(options, background, Path(tmp))
            else:
                _one_background(options, background, Path(tmp))

"""``python -m torchstereo.bench e2e``: the paper's Stereo_V configuration end to end.

Runs ``python -m torchstereo experiment=stereo_v_{white,lumpy}`` (30,000 + 30,000 stereo pairs of
32³ volumes, β = 30°, p = 2048 by default) in a child process each, and prints wall time,
images per second, the per-stage split and the child's peak resident memory.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from torchstereo.bench._common import header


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


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchstereo.bench e2e")
    parser.add_argument("--n-images", type=int, default=30000, help="images per class")
    parser.add_argument("--beta", type=float, default=30.0)
    parser.add_argument("--backgrounds", nargs="+", default=["white", "lumpy"])
    parser.add_argument("--device", default="auto", help="fabric accelerator (auto, cpu, gpu)")
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides")
    options = parser.parse_args(argv)

    header("end to end: Stereo_V, 32³, p = 2048")
    from torchstereo.io.results import read_results

    with tempfile.TemporaryDirectory() as tmp:
        for background in options.backgrounds:
            run_dir = Path(tmp) / background
            args = [
                f"experiment=stereo_v_{background}",
                f"n_images={options.n_images}",
                f"render.beta={options.beta}",
                f"fabric.accelerator={options.device}",
                "progress=false",
                "tensorboard=false",
                f"hydra.run.dir={run_dir}",
                *options.overrides,
            ]
            wall, peak_mb, code, output = _run_child(args)
            if code != 0:
                print(output)
                raise SystemExit(f"{background}: run failed with exit code {code}")
            data = read_results(run_dir / "results.h5", datasets=False)
            timing, snr = data["timing"], data["snr"]
            images = 2 * options.n_images
            stages = ", ".join(
                f"{key[:-2]} {timing[key]:.1f} s"
                for key in ("generate_s", "render_s", "accumulate_s", "estimate_s")
                if key in timing
            )
            print(
                f"{background:>6}: {images:,} images in {wall:6.1f} s wall "
                f"({timing['total_s']:.1f} s in the loop + start-up), "
                f"{images / wall:,.0f} images/s, peak RSS {peak_mb:,.0f} MB; {stages}; "
                f"SNR {snr['snr']:.3f} [{snr['ci_low']:.3f}, {snr['ci_high']:.3f}]"
            )

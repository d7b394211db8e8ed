"""``python -m torchstereo.bench startup``: the command line's start-up beside the bare imports.

Each command runs as a fresh interpreter (``sys.executable``, the caller's environment), timed
from launch to exit, and every one is preceded by the baseline ``python -c "import torch,
scipy, h5py"``, so that a change of load on the machine hits both alike. Over ``--repeats``
rounds it prints each command's median wall time and the median of its ratios to the baseline
run just before it. Targets (docs/RESULTS.md, "One core under both front doors"):

- ``help``: ``python -m torchstereo --help``, ≤ 1.3×;
- ``refused``: configurations that cannot run, each ≤ 1.3×: a misspelt key (``render.bta=10``)
  and values refused before torch is loaded (``roi=nan``, a stereo angle out of range:
  ``render.beta=400``);
- ``minimum run``: ``experiment=stereo_v_white n_images=1026`` (the smallest run the paper's
  rank allows) into a fresh folder, ≤ 2.5×.

``--only help,refused`` times a subset; ``--repeats`` (default 5) the rounds.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from torchstereo.bench._common import header, markdown, plain

BASELINE = ("-c", "import torch, scipy, h5py")

#: ``(group, label, arguments after python -m torchstereo, target ratio)``
COMMANDS = (
    ("help", "--help", ("--help",), 1.3),
    ("refused", "render.bta=10", ("render.bta=10",), 1.3),
    ("refused", "roi=nan", ("roi=nan",), 1.3),
    ("refused", "render.beta=400", ("experiment=stereo_v_white", "render.beta=400"), 1.3),
    ("minimum run", "stereo_v_white n_images=1026", ("experiment=stereo_v_white", "n_images=1026"),
     2.5),
)  # fmt: skip


def wall_seconds(args: tuple[str, ...], cwd: str) -> tuple[float, int]:
    """Wall seconds and exit code of ``python *args`` run in ``cwd``, output discarded."""
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    return time.perf_counter() - start, done.returncode


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(
        prog="python -m torchstereo.bench startup",
        description=plain(__doc__).split("\n", 1)[0],
    )
    ap.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    ap.add_argument(
        "--only",
        default="help,refused,minimum run",
        help="comma-separated groups to time: help, refused, minimum run",
    )
    options = ap.parse_args(argv)
    groups = {g.strip() for g in options.only.split(",")}
    known = {c[0] for c in COMMANDS}
    if not groups <= known:
        ap.error(f"--only: unknown group(s) {sorted(groups - known)}; choose from {sorted(known)}")
    commands = [c for c in COMMANDS if c[0] in groups]
    header(f"start-up: {len(commands)} commands, {options.repeats} rounds beside the imports")
    base: list[float] = []
    times: dict[str, list[float]] = {label: [] for _, label, _, _ in commands}
    ratios: dict[str, list[float]] = {label: [] for _, label, _, _ in commands}
    codes: dict[str, set[int]] = {label: set() for _, label, _, _ in commands}
    with tempfile.TemporaryDirectory() as folder:
        for round_ in range(options.repeats):
            for _, label, args, _ in commands:
                reference, _ = wall_seconds(BASELINE, folder)
                run_dir = Path(folder) / f"run{round_}-{len(base)}"  # never a finished run
                extra = (f"hydra.run.dir={run_dir}",) if "=" in " ".join(args) else ()
                seconds, code = wall_seconds(("-m", "torchstereo", *args, *extra), folder)
                base.append(reference)
                times[label].append(seconds)
                ratios[label].append(seconds / reference)
                codes[label].add(code)
    rows, out = [], {"baseline_s": statistics.median(base)}
    for group, label, _, target in commands:
        ratio = statistics.median(ratios[label])
        out[label] = {"seconds": statistics.median(times[label]), "ratio": ratio}
        rows.append([
            group, f"`{label}`", f"{statistics.median(times[label]):.2f}", f"{ratio:.2f}×",
            f"≤ {target:g}×", "yes" if ratio <= target else "no",
            ",".join(str(c) for c in sorted(codes[label])),
        ])  # fmt: skip
    print(f"baseline `python -c \"import torch, scipy, h5py\"`: median {out['baseline_s']:.2f} s "
          f"over {len(base)} runs")  # fmt: skip
    print(markdown(["group", "command", "median s", "ratio", "target", "met", "exit"], rows))
    return out


if __name__ == "__main__":
    main()

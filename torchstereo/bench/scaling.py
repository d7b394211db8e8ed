"""``python -m torchstereo.bench scaling``: wall time and memory against images and volume size.

Runs ``python -m torchstereo experiment=stereo_v_white`` in child processes: once per
``--n-images`` at 32³ (the N·p² term of the accumulation and the N·voxels terms of generation
and rendering grow with N; the p³ estimate and the start-up do not), and once per ``--sizes``
edge at ``--size-images`` images per class (voxels grow as D³, p as 2·D² up to the region of
interest ``--roi-above``). Each row gives the median wall time of ``--repeats`` runs, the
stages of the last one, the peak resident memory and the wall time of the floor measured in this
process beside it (``torch.randn`` for every volume and the float64 XᵀX of every data vector,
:func:`torchstereo.bench.e2e.floor_seconds`). The start-up beside the bare imports is
``python -m torchstereo.bench startup``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from torchstereo.bench._common import header
from torchstereo.bench.e2e import _run_child, floor_seconds


def _row(args: list[str], run_dir: Path, repeats: int, images: int, p: int, numel: int) -> str:
    from torchstereo.io.results import read_results

    walls, floors, peaks = [], [], []
    for repeat in range(repeats):
        floors.append(floor_seconds(images, p=p, numel=numel))
        folder = run_dir / str(repeat)
        wall, peak, code, output = _run_child([*args, f"hydra.run.dir={folder}"])
        if code != 0:
            print(output)
            raise SystemExit(f"run failed with exit code {code}: {' '.join(args)}")
        walls.append(wall)
        peaks.append(peak)
    timing = read_results(folder / "results.h5", datasets=False)["timing"]
    wall, floor = statistics.median(walls), statistics.median(floors)
    stages = " | ".join(
        f"{timing.get(key, 0.0):.2f}"
        for key in ("generate_s", "render_s", "accumulate_s", "total_s", "estimate_s")
    )
    return f"{wall:.2f} | {floor:.2f} | {wall / floor:.2f} | {stages} | {max(peaks):,.0f}"


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchstereo.bench scaling")
    parser.add_argument("--n-images", type=int, nargs="*", default=[1100, 3000, 10000, 30000])
    parser.add_argument("--sizes", type=int, nargs="*", default=[16, 32, 48, 64])
    parser.add_argument("--size-images", type=int, default=5000, help="images per class")
    parser.add_argument("--roi-above", type=int, default=48, help="edges above it get roi=32")
    parser.add_argument("--repeats", type=int, default=3, help="runs per row (median)")
    options = parser.parse_args(argv)

    header("scaling: Stereo_V white noise, β = 30°")
    columns = (
        "wall s | floor s | × floor | generate s | render s | accumulate s | loop s | "
        "estimate s | peak RSS MB"
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = ["experiment=stereo_v_white", "progress=false", "tensorboard=false"]
        print(f"| n_images per class | p | {columns} |")
        for n in options.n_images:
            args = [*base, f"n_images={n}"]
            row = _row(args, tmp / f"n{n}", options.repeats, 2 * n, 2048, 32**3)
            print(f"| {n:,} | 2048 | {row} |", flush=True)
        print(f"| size | p | {columns} |")
        for size in options.sizes:
            roi = 32 if size > options.roi_above else None
            side = roi or size
            p = 2 * side * side
            args = [*base, f"size={size}", f"n_images={options.size_images}"]
            args += [f"roi={roi}"] if roi else []
            row = _row(args, tmp / f"s{size}", options.repeats, 2 * options.size_images, p, size**3)
            label = f"{size}³" + (f" (roi={roi})" if roi else "")
            print(f"| {label} | {p} | {row} |", flush=True)

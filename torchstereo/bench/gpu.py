"""``python -m torchstereo.bench gpu``: the paper's Stereo_V run on one CUDA device.

Two measurements of ``experiment=stereo_v_white`` (30,000 + 30,000 stereo pairs of 32³ volumes,
β = 30°, p = 2048 by default), with the Observer, the volume buffer and the float64 moments
resident on the GPU:

- end to end: ``run(cfg)`` in this process, wall time from the call to the returned SNR
  (median of ``--repeats``), after one short warm-up run;
- per stage: a few batches through the Observer's stages one by one (generate, render,
  display, read out, accumulate), each timed between ``torch.cuda.synchronize()`` calls;
- host syncs: the same stages run under ``torch.cuda.set_sync_debug_mode("warn")``, which
  warns at every operation that waits for the device (a copy to the host, ``.item()``). The
  count after a warm-up batch should be 0; the lines that synchronise are printed otherwise.

White noise is drawn by the counter-based Philox4x32-10 stream on the device (``--rng philox``,
the default: ``background.rng=philox``), so that no stage runs on the host; ``--rng mt19937``
measures the per-volume CPU generators of the published results, whose volumes are copied to
the device.

Without CUDA it prints why and exits with status 2.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchstereo.bench._common import header


def _overrides(options: argparse.Namespace, n_images: int) -> list[str]:
    return [
        f"experiment=stereo_v_{options.background}",
        f"n_images={n_images}",
        f"render.beta={options.beta}",
        f"batch_size={options.batch_size}",
        "fabric.accelerator=gpu",
        "progress=false",
        "tensorboard=false",
        "log_every=0",
        "force=true",
        *([f"background.rng={options.rng}"] if options.background == "white" else []),
        *options.overrides,
    ]


def end_to_end(options: argparse.Namespace) -> list[float]:
    """Wall seconds of ``run(cfg)`` on the GPU, one per repeat (after a warm-up)."""
    from torchstereo import compose, run

    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        warm = compose(_overrides(options, 2 * options.batch_size))
        run(warm, output_dir=Path(tmp) / "warm-up")
        for repeat in range(options.repeats):
            cfg = compose(_overrides(options, options.n_images))
            torch.cuda.synchronize()
            start = time.perf_counter()
            result = run(cfg, output_dir=Path(tmp) / f"run{repeat}")
            torch.cuda.synchronize()
            walls.append(time.perf_counter() - start)
            print(
                f"  run {repeat + 1}: {walls[-1]:.2f} s, SNR {result['snr']:.4f} "
                f"[{result['ci_low']:.4f}, {result['ci_high']:.4f}], "
                f"loop {result.timing['total_s']:.2f} s"
            )
    return walls


def _stages_on(options: argparse.Namespace, device: str):
    """The Observer of the configuration, a moment accumulator and a volume buffer on ``device``."""
    from torchstereo import compose
    from torchstereo.engine.grid import build_points
    from torchstereo.stats import CovarianceAccumulator

    point = build_points(compose(_overrides(options, options.n_images)))[0]
    observer = point.observer.to(device)
    accumulator = CovarianceAccumulator(observer.p_accumulated, device=device)
    buffer = torch.empty((options.batch_size, *observer.background.shape), device=device)
    return observer, accumulator, buffer


#: What PyTorch warns at an operation that waits for the device in sync debug mode "warn".
SYNC_WARNING = "called a synchronizing CUDA operation"


def host_syncs(
    options: argparse.Namespace,
    batches: int = 3,
    device: str = "cuda",
    set_mode=None,
) -> list[str]:
    """``file:line`` of every operation that waited for the device in ``batches`` steps (after
    a warm-up step) of the Observer's stages; ``set_mode`` sets the sync debug mode
    (default ``torch.cuda.set_sync_debug_mode``)."""
    import warnings

    set_mode = torch.cuda.set_sync_debug_mode if set_mode is None else set_mode
    observer, accumulator, buffer = _stages_on(options, device)
    found: list[str] = []
    for batch in range(batches + 1):
        indices = torch.arange(batch * options.batch_size, (batch + 1) * options.batch_size)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            set_mode("warn")
            try:
                volumes = observer.sample(indices, 0, "present", out=buffer)
                shown = observer.show(observer.render(volumes, "present"), indices, 0, "present")
                accumulator.update(observer.readout(shown, indices, 0, "present"))
            finally:
                set_mode("default")
        if batch > 0:  # the first step may wait once for lazy initialisation
            found += [f"{w.filename}:{w.lineno}" for w in caught if SYNC_WARNING in str(w.message)]
    return found


def per_stage(
    options: argparse.Namespace, batches: int = 10, device: str = "cuda"
) -> dict[str, float]:
    """Seconds per batch of each stage of the Observer on ``device`` (medians over batches)."""

    observer, accumulator, buffer = _stages_on(options, device)
    times: dict[str, list[float]] = {}
    synchronize = torch.cuda.synchronize if observer.device.type == "cuda" else lambda: None

    def timed(name, fn, *args, **kwargs):
        synchronize()
        start = time.perf_counter()
        value = fn(*args, **kwargs)
        synchronize()
        times.setdefault(name, []).append(time.perf_counter() - start)
        return value

    for batch in range(batches + 1):  # the first batch warms up kernels and caches
        indices = torch.arange(batch * options.batch_size, (batch + 1) * options.batch_size)
        volumes = timed("generate", observer.sample, indices, 0, "present", out=buffer)
        views = timed("render", observer.render, volumes, "present")
        shown = timed("display", observer.show, views, indices, 0, "present")
        vectors = timed("readout", observer.readout, shown, indices, 0, "present")
        timed("accumulate", accumulator.update, vectors)
        if batch == 0:
            times.clear()
    return {name: statistics.median(values) for name, values in times.items()}


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchstereo.bench gpu")
    parser.add_argument("--n-images", type=int, default=30000, help="images per class")
    parser.add_argument("--beta", type=float, default=30.0)
    parser.add_argument("--background", default="white", choices=("white", "lumpy"))
    parser.add_argument(
        "--rng", default="philox", choices=("philox", "mt19937"), help="white noise's stream"
    )
    parser.add_argument("--batch-size", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides")
    options = parser.parse_args(argv)
    if not torch.cuda.is_available():
        print("bench gpu: no CUDA device is available (torch.cuda.is_available() is False); "
              "run it on a machine with an NVIDIA GPU and a CUDA build of PyTorch")  # fmt: skip
        raise SystemExit(2)
    stream = f" (rng={options.rng})" if options.background == "white" else ""
    header(
        f"GPU: Stereo_V {options.background}{stream}, 32³, p = 2048 on "
        f"{torch.cuda.get_device_name()}"
    )
    stages = per_stage(options)
    total = sum(stages.values())
    for name, seconds in stages.items():
        print(f"  {name:>10}: {1e3 * seconds:8.2f} ms per batch of {options.batch_size}")
    print(f"  {'all':>10}: {1e3 * total:8.2f} ms, {options.batch_size / total:,.0f} images/s "
          "(one class)")  # fmt: skip
    syncs = host_syncs(options)
    print(f"  host syncs in 3 steps after a warm-up: {len(syncs)} (target 0)")
    for place in sorted(set(syncs)):
        print(f"    {place}: {syncs.count(place)}")
    walls = end_to_end(options)
    median = statistics.median(walls)
    print(f"end to end: {2 * options.n_images:,} images in {median:.2f} s (median of "
          f"{len(walls)}), {2 * options.n_images / median:,.0f} images/s")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])

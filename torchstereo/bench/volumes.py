"""``python -m torchstereo.bench volumes``: background sampling rates next to raw ``torch.randn``.

For each background at the paper's 32³ (white noise N(0, 1); lumpy with 800 lumps of variance
3 and amplitude 0.03 display units, fixed and Poisson count; clustered lumpy with its defaults)
the benchmark prints volumes per second, the raw ``torch.randn`` rate in volumes of the same
size measured just before it in the same process (``randn(..., out=buffer)``, so no fresh
memory), and their ratio. White noise is also drawn from the counter-based Philox4x32-10
stream (``rng=philox``), which is made for GPUs and is slower on a CPU. "out= reused" rows
pass a reused output buffer to ``sample`` as well. Rates are medians over repeats; ratios
survive a busy machine better than rates do.
"vol/CPU-s" is volumes per CPU-second used by this process (all threads): the cost of a
volume even when other processes leave fewer cores than the thread count.

Targets (2 CPU cores): white noise >= 0.8 × the raw randn rate; lumpy >= 10,000 volumes/s;
clustered lumpy >= 0.25 × the raw randn rate (issue #16; its error against the direct float64
blob sum is measured by ``python -m torchstereo.bench speed-vs-error --parts clustered``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from torchstereo.bench._common import header, median_seconds, plain, randn_rate
from torchstereo.volumes import ClusteredLumpy, Lumpy, WhiteNoise


def _rate(background, batch: int, repeats: int, *, reuse: bool = False) -> tuple[float, float]:
    """Volumes per second (median wall time) and per CPU-second of this process."""
    counter = iter(range(10**9))
    out = torch.empty((batch, *background.shape)) if reuse else None
    cpu: list[float] = []

    def run() -> None:
        start = next(counter) * batch
        t0 = time.process_time()
        background.sample(range(start, start + batch), seed=0, out=out)
        cpu.append(time.process_time() - t0)

    wall = median_seconds(run, repeats=repeats)
    return batch / wall, batch / statistics.median(cpu[1:])


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m torchstereo.bench volumes", description=plain(__doc__)
    )
    parser.add_argument("--size", type=int, default=32, help="cube side (default 32)")
    parser.add_argument("--batch", type=int, default=256, help="volumes per call (default 256)")
    parser.add_argument(
        "--clustered-batch", type=int, default=8, help="volumes per call for ClusteredLumpy"
    )
    parser.add_argument("--repeats", type=int, default=7, help="timed calls per rate (median)")
    args = parser.parse_args(argv)

    size, batch, repeats = args.size, args.batch, args.repeats
    header(f"volumes {size}³, batch {batch}")
    white, lumpy = WhiteNoise(size=size), Lumpy(size=size)
    clustered = ClusteredLumpy(size=size)
    cases = [
        ("WhiteNoise N(0, 1)", white, batch, ("randn", 0.8), False),
        ("  same, out= reused", white, batch, ("randn", 0.8), True),
        ("  rng=philox, reused", WhiteNoise(size=size, rng="philox"), batch, None, True),
        ("Lumpy fixed 800", lumpy, batch, ("abs", 10_000.0), False),
        ("  same, out= reused", lumpy, batch, ("abs", 10_000.0), True),
        ("Lumpy Poisson 800", Lumpy(size=size, poisson=True), batch, None, False),
        ("ClusteredLumpy", clustered, args.clustered_batch, ("randn", 0.25), False),
    ]
    columns = f"{'volumes/s':>11}{'vol/CPU-s':>11}{'randn vol/s':>13}{'ratio':>7}"
    print(f"{'background':<22}{columns}  target")
    for name, background, n, target, reuse in cases:
        raw = randn_rate(size**3, batch, repeats=repeats)
        rate, per_cpu = _rate(background, n, repeats, reuse=reuse)
        verdict = ""
        if target is not None:
            kind, value = target
            ok = rate >= value * raw if kind == "randn" else rate >= value
            need = f">= {value}× randn" if kind == "randn" else f">= {value:,.0f}/s"
            verdict = f"{need}: {'met' if ok else 'NOT met'}"
        print(
            f"{name:<22}{rate:>11,.0f}{per_cpu:>11,.0f}{raw:>13,.0f}{rate / raw:>7.2f}  {verdict}"
        )
    print(
        f"(clustered lumpy: {clustered.expected_clusters * clustered.n_bar:.0f} blobs per volume "
        "on average, each evaluated at every voxel)"
    )
    print(
        f"(lumpy: {lumpy.expected_drawn:.1f} of {lumpy.n_lumps} lumps drawn per volume on average, "
        f"reach {lumpy.reach:.2f} voxels, truncation {lumpy.truncation:g}; "
        f"{torch.get_num_threads()} threads)"
    )
    # Rows without out= pay first-touch page faults on a fresh output; PyTorch backs large CPU
    # allocations with transparent huge pages (fewer faults) when this is set before start-up.
    thp = os.environ.get("THP_MEM_ALLOC_ENABLE", "unset")
    print(f"(fresh outputs: THP_MEM_ALLOC_ENABLE={thp})")

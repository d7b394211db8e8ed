"""``python -m torchstereo.bench overlap``: generation one batch ahead of rendering and
accumulation, against the run loop's order.

The run loop (:class:`torchstereo.engine.loop.StreamingLoop`) generates a batch, then renders,
displays and accumulates it, each stage with every CPU thread. This benchmark times three ways
of doing the same work in one process, over ``--steps`` batches of both classes of
``experiment=stereo_v_{--background}`` (the paper's Stereo_V, 32³, β = 30°):

- ``sequential``: the loop's order, every stage with ``--threads`` threads;
- ``sequential, 1 thread``: the same order on one thread;
- ``overlapped``: a second thread generates batch k + 1 (both classes, into a second pair of
  buffers) while the first renders, displays and accumulates batch k, one thread each.

Repeats are interleaved, and medians are printed with the ratio sequential / overlapped
(above 1, overlapping pays). Both orders must give the same float64 moments bit for bit, since
every volume depends only on the seed, its class and its index; the benchmark checks this and
stops if they differ.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import threading
import time
from collections.abc import Iterator

import torch

from torchstereo.bench._common import header

SEED = 0


def _generate(observer, indices: torch.Tensor, buffers: list[torch.Tensor]) -> list:
    """Both classes' volumes of one batch, into ``buffers`` (absent, present)."""
    return [
        observer.sample(indices, SEED, cls, out=buffer)
        for cls, buffer in zip(("absent", "present"), buffers, strict=True)
    ]


def _consume(observer, indices, volumes: list, accumulators: list, signal_buffer) -> None:
    """Render, display, read out and accumulate both classes, as the run loop does."""
    for cls, batch, accumulator in zip(("absent", "present"), volumes, accumulators, strict=True):
        out = signal_buffer if cls == "present" else None
        views = observer.render(batch, cls, out=out)
        shown = observer.show(views, indices, SEED, cls)
        accumulator.update(observer.readout(shown, indices, SEED, cls))


@contextlib.contextmanager
def _stages_unserialised() -> Iterator[None]:
    """Let sampling and rendering run at once on two threads.

    :func:`~torchstereo.volumes._parallel.volume_threads` holds a process-wide lock while a
    stage lowers the thread count, so that two stages never change it at once. With one thread
    for every stage there is nothing to change, so the lock can be lifted here."""
    from torchstereo.volumes import _parallel

    lock = _parallel._LOCK
    _parallel._LOCK = contextlib.nullcontext()
    try:
        yield
    finally:
        _parallel._LOCK = lock


class _Job:
    """The paper's observer, its buffers and the batches of one timed pass."""

    def __init__(self, options: argparse.Namespace) -> None:
        from torchstereo.config import compose
        from torchstereo.engine.grid import build_points

        cfg = compose(
            [
                f"experiment=stereo_v_{options.background}",
                f"batch_size={options.batch}",
                *options.overrides,
            ]
        )
        self.observer = build_points(cfg)[0].observer
        self.observer.renderer.build()
        self.steps, self.batch = options.steps, options.batch
        shape = (options.batch, *self.observer.background.shape)
        self.buffers = [[torch.empty(shape), torch.empty(shape)] for _ in range(2)]
        self.signal_buffer = torch.empty(shape)

    def indices(self, step: int) -> torch.Tensor:
        return torch.arange(step * self.batch, (step + 1) * self.batch)

    def accumulators(self) -> list:
        from torchstereo.stats import CovarianceAccumulator

        return [CovarianceAccumulator(self.observer.p_accumulated) for _ in range(2)]

    def sequential(self, threads: int) -> tuple[float, list]:
        torch.set_num_threads(threads)
        accumulators = self.accumulators()
        start = time.perf_counter()
        for step in range(self.steps):
            volumes = _generate(self.observer, self.indices(step), self.buffers[0])
            _consume(self.observer, self.indices(step), volumes, accumulators, self.signal_buffer)
        return time.perf_counter() - start, accumulators

    def overlapped(self) -> tuple[float, list]:
        torch.set_num_threads(1)
        accumulators = self.accumulators()
        ready: dict[int, list] = {}

        def generate(step: int) -> None:
            torch.set_num_threads(1)  # per thread
            ready[step] = _generate(self.observer, self.indices(step), self.buffers[step % 2])

        with _stages_unserialised():
            start = time.perf_counter()
            worker = threading.Thread(target=generate, args=(0,))
            worker.start()
            for step in range(self.steps):
                worker.join()
                if step not in ready:
                    raise RuntimeError(f"generating batch {step} failed")
                volumes = ready.pop(step)
                if step + 1 < self.steps:  # into the other pair of buffers
                    worker = threading.Thread(target=generate, args=(step + 1,))
                    worker.start()
                _consume(self.observer, self.indices(step), volumes, accumulators,
                         self.signal_buffer)  # fmt: skip
            return time.perf_counter() - start, accumulators


def _same_moments(first: list, second: list) -> bool:
    return all(
        torch.equal(a.mean, b.mean) and torch.equal(a.scatter, b.scatter)
        for a, b in zip(first, second, strict=True)
    )


def main(argv: list[str]) -> dict[str, float]:
    parser = argparse.ArgumentParser(prog="python -m torchstereo.bench overlap")
    parser.add_argument("--background", choices=("white", "lumpy"), default="white")
    parser.add_argument("--steps", type=int, default=12, help="batches of both classes")
    parser.add_argument("--batch", type=int, default=500, help="volumes per batch and class")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds (median)")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides")
    options = parser.parse_args(argv)
    for name in ("steps", "batch", "repeats", "threads"):
        if getattr(options, name) < 1:
            raise SystemExit(f"--{name} must be at least 1, got {getattr(options, name)}")

    threads = torch.get_num_threads()
    header(f"overlap: Stereo_V {options.background}, {options.steps} batches of {options.batch}")
    job = _Job(options)
    times: dict[str, list[float]] = {"sequential": [], "sequential, 1 thread": [], "overlapped": []}
    try:
        job.sequential(options.threads)  # warm-up: first-touch pages, lazily built tables
        for _ in range(options.repeats):
            seconds, reference = job.sequential(options.threads)
            times["sequential"].append(seconds)
            times["sequential, 1 thread"].append(job.sequential(1)[0])
            seconds, moments = job.overlapped()
            times["overlapped"].append(seconds)
            if not _same_moments(reference, moments):
                raise SystemExit("overlapped generation changed the moments: a bug, not a timing")
    finally:
        torch.set_num_threads(threads)
    images = 2 * options.steps * options.batch
    medians = {name: statistics.median(values) for name, values in times.items()}
    for name, values in times.items():
        spread = ", ".join(f"{v:.2f}" for v in values)
        print(
            f"{name:<21} {medians[name]:6.2f} s (rounds: {spread}), "
            f"{images / medians[name]:,.0f} images/s"
        )
    ratios = [s / o for s, o in zip(times["sequential"], times["overlapped"], strict=True)]
    ratio = medians["sequential"] / medians["overlapped"]
    print(
        f"sequential ({options.threads} threads) / overlapped (1 + 1): {ratio:.2f}× "
        f"(per round {min(ratios):.2f}–{max(ratios):.2f}×; above 1, overlapping pays); "
        "moments equal bit for bit"
    )
    return {**medians, "ratio": ratio}


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])

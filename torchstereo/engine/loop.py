"""The streaming pass of one rank over every grid point of a run (paper Fig. 4).

Each batch of image indices is generated once per class and shared by every point: the
signal-absent images by all amplitudes, the background realisations of the signal-present class
by all amplitudes and angles. A point's moments are therefore exactly those of the equivalent
single run (volume i depends only on seed, class and i), and differences between points are
paired. Volumes, views and float64 moments stay on ``fabric.device``; only the exact rank merge
(:meth:`~torchstereo.stats.CovarianceAccumulator.sync`) crosses processes.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from torchstereo.engine.estimate import estimate
from torchstereo.engine.points import GridPoint, Moments, stream_sizes
from torchstereo.engine.schedule import Schedule, block_end_steps, evaluation_steps
from torchstereo.engine.state import StreamState
from torchstereo.io.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from torchstereo.io.tensorboard import RunLogger
from torchstereo.settings import RunSettings
from torchstereo.stats.jackknife import unmerge_moments

log = logging.getLogger("torchstereo")


@dataclass(frozen=True)
class PassKind:
    """What tells one pass over the images from another: the prefix of its checkpoints (a
    checkpoint resumes only a pass of its own kind), whether its finished moments are
    checkpointed (a training pass, which the main pass follows), whether it estimates at
    ``report_at``/``log_every`` on the way, and whether it keeps the totals of its images."""

    prefix: str = ""
    keep_final: bool = False
    evaluates: bool = True
    keeps_totals: bool = True

    def block_moments(self, blocks: dict[str, Any]) -> dict[str, Any]:
        """The moments a block end estimates: the block's own (paired blocks)."""
        return blocks

    def label(self, observer: str, *, announce: bool = False) -> str:
        """How the progress bar and the log name the pass."""
        return observer


@dataclass(frozen=True)
class JackknifePass(PassKind):
    """The delete-one-block jackknife's second pass (``jackknife_blocks``): each block end
    estimates every point on the ``totals`` of the first pass without the block
    (:func:`~torchstereo.stats.jackknife.unmerge_moments`), so the pass keeps no totals."""

    totals: dict[str, Any] = field(default_factory=dict, repr=False)
    prefix: str = "jackknife-"
    evaluates: bool = False
    keeps_totals: bool = False

    def block_moments(self, blocks: dict[str, Any]) -> dict[str, Any]:
        return {name: unmerge_moments(self.totals[name], block) for name, block in blocks.items()}

    def label(self, observer: str, *, announce: bool = False) -> str:
        return "jackknife pass" if announce else f"{observer} jackknife"


#: The run's own pass; the training pass of a two-stage readout.
MAIN_PASS = PassKind()
TRAINING_PASS = PassKind(prefix="train-", keep_final=True, evaluates=False)


class StreamingLoop:
    """Generate, render, display, read out and accumulate every batch of one rank.

    Args:
        fabric: the Lightning Fabric of the run (ranks, device, collectives).
        points: the grid points, their observers already on ``fabric.device``.
        settings: the run's settings (:class:`~torchstereo.settings.RunSettings`: ``n_images``,
            ``batch_size``, ``seed``, checkpointing,
            ``paired_blocks``, ``report_at``/``log_every``, ``samples_to_save``).
        out: the run folder; checkpoints go to ``out/checkpoints/<prefix>rank<r>.pt``. ``None``:
            a pass in memory (:class:`~torchstereo.experiment.Experiment`), which neither
            resumes nor saves, and which Ctrl-C stops as it stops any call.
        run_fingerprint: what decides the run's numbers (its configuration and input data);
            a checkpoint resumes only a pass of the same fingerprint, kind and world size.
        kind: which pass this is (:data:`MAIN_PASS`, :data:`TRAINING_PASS` or a
            :class:`JackknifePass`): its checkpoints' prefix, whether its end is checkpointed,
            whether it estimates along the way, and what a block end estimates.
        logger: running estimates go there (rank 0 of a single point only).
        sample_rows: keep the readout vectors of the first this many images of each stream
            (the decision-variable sample of the interval, :attr:`readout_sample`).
    """

    def __init__(
        self,
        fabric: Any,
        points: list[GridPoint],
        settings: RunSettings,
        out: Path | None,
        *,
        run_fingerprint: str,
        kind: PassKind | None = None,
        logger: RunLogger | None = None,
        sample_rows: int = 0,
    ) -> None:
        self.fabric, self.points, self.settings = fabric, points, settings
        self.kind = kind = MAIN_PASS if kind is None else kind
        self.rank, world = fabric.global_rank, fabric.world_size
        self.device = fabric.device
        self.classes = points[0].estimator.classes
        self.schedule = Schedule(settings.n_images, settings.batch_size, world)
        n_blocks = int(settings.paired_blocks or 0)
        self.block_ends = block_end_steps(self.schedule, n_blocks)
        single = len(points) == 1
        self.evaluations = {}
        if single and not n_blocks and kind.evaluates:
            marks = {"report_at": settings.report_at, "log_every": settings.log_every}
            self.evaluations = evaluation_steps(self.schedule, **marks)
        self.state = StreamState.create(
            stream_sizes(points),
            device=self.device,
            max_bytes=int(settings.max_covariance_gb * 1e9),
            paired_blocks=bool(n_blocks),
            points=tuple(point.name for point in points),
            totals=kind.keeps_totals,
            sample_rows=sample_rows,
        )
        self.in_memory = out is None  # no resume, no checkpoint, no logs, no rank merge
        self.checkpoint = None if out is None else checkpoint_path(out, self.rank, kind.prefix)
        self.key = f"{run_fingerprint}{kind.prefix}-world{world}"
        self.logger = logger or RunLogger(out, enabled=False)
        background = points[0].observer.background
        shape = (settings.batch_size, *background.shape)
        dtype = getattr(background, "dtype", torch.float32)  # given float64 images stay so
        self.buffer = torch.empty(shape, dtype=dtype, device=self.device)  # reused: fresh
        # pages cost faults
        self.class_sizes = class_sizes(points[0].observer, self.classes)
        self._with_signal: torch.Tensor | None = None
        # the ranks' Ctrl-C flags: two device scalars used in turn, and the sum in flight
        self._stop_flags = torch.zeros(2, device=self.device) if world > 1 else None
        self._stop_sum: torch.Tensor | None = None

    # ------------------------------------------------------------------ one batch
    def process(self, indices: torch.Tensor) -> None:
        """Both classes of one batch of indices, for every point: the volumes are sampled
        once per class and go through each point's chain (:meth:`Observer.vectors`)."""
        first = self.points[0].observer
        for cls in self.classes:
            batch = self._of_class(indices, cls)
            if not len(batch):
                continue
            t0 = time.perf_counter()
            volumes = first.sample(batch, self.settings.seed, cls, out=self.buffer[: len(batch)])
            self._tick("generate_s", t0)
            if cls == "absent":  # the signal-absent views depend on S only: one per angle
                for point in self._one_point_per_angle():
                    self._accumulate(point.absent_key, point, volumes, batch, cls)
            else:
                for point in self.points:
                    out = self._signal_buffer(volumes)
                    self._accumulate(point.present_key, point, volumes, batch, cls, out=out)

    def _of_class(self, indices: torch.Tensor, cls: str) -> torch.Tensor:
        """The batch's indices that class ``cls`` holds (a class of given images may hold
        fewer images than the other)."""
        size = self.class_sizes.get(cls)
        if size is None or int(indices[-1]) < size:
            return indices
        return indices[indices < size]

    def _signal_buffer(self, volumes: torch.Tensor) -> torch.Tensor:
        """A second volume buffer, reused, for ``volumes + s`` of the signal-present class."""
        if self._with_signal is None:
            self._with_signal = torch.empty_like(self.buffer)
        return self._with_signal[: len(volumes)]

    def _one_point_per_angle(self) -> list[GridPoint]:
        unique: dict[str, GridPoint] = {}
        for point in self.points:
            unique.setdefault(point.absent_key, point)
        return list(unique.values())

    def _accumulate(self, key: str, point: GridPoint, volumes, indices, cls: str, out=None):
        """One point's vectors of the batch into its moments, its readout sample and, for the
        first batch, its sample images; the stages timed through the chain's hook."""
        clock = {"since": time.perf_counter()}
        timers = {"render": "render_s", "display": "display_s", "readout": "accumulate_s"}

        def hook(stage: str, tensor: torch.Tensor) -> None:
            clock["since"] = self._tick(timers[stage], clock["since"])
            if stage == "display" and indices[0] == 0 and key not in self.state.samples:
                self.state.samples[key] = tensor[: self.settings.samples_to_save].detach().clone()

        observer, seed = point.observer, self.settings.seed
        vectors = observer.vectors(volumes, indices, seed, cls, out=out, hook=hook)
        self.state.current[key].update(vectors)
        self.state.keep_readout(key, indices, vectors)
        self._tick("accumulate_s", clock["since"])

    def _tick(self, name: str, since: float) -> float:
        now = time.perf_counter()
        self.state.timing[name] += now - since
        return now

    # ------------------------------------------------------------------ the pass
    def run(self) -> StreamedPass:
        """Every step from the checkpoint on; returns what the pass hands on (on every rank:
        the merged moments, the readout sample, its timing and records)."""
        self._resume()
        progress = self._progress()
        interrupt = _NoDeferral() if self.in_memory else DeferredInterrupt()
        self._wall = (time.perf_counter(), self.state.timing["total_s"])
        try:
            for step in range(self.state.next_step, self.schedule.n_steps):
                self._step(step)
                if progress is not None:
                    progress.update(self.images(self.schedule.images_after(step)) - progress.n)
                if self._stop_requested(interrupt, step):
                    self._save(step + 1)
                    if self.rank == 0:
                        log.warning("interrupted: checkpoint saved in %s", self.checkpoint.parent)
                    raise StepsInterrupted(f"rank {self.rank} stopped after step {step}")
        finally:
            interrupt.restore()
            if progress is not None:
                progress.close()
        self._announce_estimates()
        merged = self.merged()
        readout_sample = self._merged_readout_sample()
        self.state.timing["total_s"] = self.elapsed()
        keep = self.kind.keep_final or self.settings.keep_checkpoints or self.fabric.world_size > 1
        if keep and not self.in_memory:
            # the training pass's moments outlive it (the main pass follows), and ranks resume
            # only from checkpoints of one step; one process saves only if its finish fails
            self.save_final()
        return StreamedPass(
            moments=merged, readout_sample=readout_sample, class_sizes=self.class_sizes,
            state=self.state, logger=self.logger, n_images=self.schedule.n_images,
            elapsed=self.elapsed,
        )  # fmt: skip

    def save_final(self) -> None:
        """Checkpoint every image of the pass (a rerun then recomputes none of them)."""
        self._save(self.schedule.n_steps)

    def images(self, per_class: int) -> int:
        """Images of both classes after ``per_class`` per class (every throughput counts them
        so): ``per_class`` for each class, or all a smaller class of given images holds."""
        return images_of_both(self.class_sizes, per_class)

    def _announce_estimates(self) -> None:
        """One line when the images are streamed and the silent part (merge, estimates,
        files) begins; each point's SNR line then gives its estimate's seconds. A pass in
        memory is a library call, and logs nothing."""
        if self.rank != 0 or self.in_memory:
            return
        loop_s = self.elapsed()
        images = self.images(self.schedule.n_images)
        what = self.kind.label(self.points[0].observer.name, announce=True)
        log.info(
            "%s: %s images streamed in %.1f s (loop only: %s images/s); estimating %d point%s",
            what,
            f"{images:,}",
            loop_s,
            f"{images / max(loop_s, 1e-12):,.0f}",
            len(self.points),
            "" if len(self.points) == 1 else "s",
        )

    def _step(self, step: int) -> None:
        indices = self.schedule.indices(step, self.rank)
        if indices is not None:
            self.process(indices)
        if step in self.block_ends:
            self._close_block()
        kind = self.evaluations.get(step)
        if kind is not None:
            self._evaluate(self.schedule.images_after(step), keep=kind == "report")
        if self.in_memory:
            return
        if (step + 1) % self.settings.checkpoint_every == 0 and step + 1 < self.schedule.n_steps:
            self._save(step + 1)

    def merged(self, which: dict | None = None) -> dict[str, Any]:
        """The accumulators merged over all ranks (collective)."""
        which = self.state.accumulators if which is None else which
        if self.in_memory and self.fabric.world_size == 1:
            return dict(which)  # a pass in memory: no rank to merge, no state to keep intact
        return {name: acc.sync(self.fabric) for name, acc in which.items()}

    def _merged_readout_sample(self) -> dict[str, torch.Tensor]:
        """The readout samples summed over the ranks (collective): each image's row was
        filled by the one rank that processed it, zeros elsewhere."""
        if self.fabric.world_size == 1 or not self.state.sample_rows:
            return dict(self.state.readout_sample)
        sizes, rows = self.state._sample_sizes, self.state.sample_rows
        mine = self.state.readout_sample  # empty on a rank that had no batch: all zeros
        return {
            name: self.fabric.all_reduce(
                mine[name].double() if name in mine else
                torch.zeros(rows, sizes[name], dtype=torch.float64, device=self.device),
                reduce_op="sum",
            )
            for name in sorted(sizes)
        }  # fmt: skip

    def moments_of(self, point: GridPoint, merged: dict) -> tuple[Any, Any]:
        return merged[point.absent_key], merged.get(point.present_key)

    def _close_block(self) -> None:
        """Paired blocks (batch means): each block's moments are estimated alone, for every
        point from the same images, then merged into the totals (which are unchanged); what a
        block end estimates is the pass kind's (:meth:`PassKind.block_moments`)."""
        merged = self.kind.block_moments(self.merged(self.state.blocks))
        if self.rank == 0:
            for point in self.points:
                result = estimate(point, *self.moments_of(point, merged), final=False)
                record = self.state.block_record[point.name]
                record["n_images"].append(merged[point.absent_key].n)
                record["snr"].append(math.nan if result is None else result.snr)
                record["snr2_unbiased"].append(math.nan if result is None else result.snr2_unbiased)
        self.state.close_block()

    def _evaluate(self, n_images: int, *, keep: bool) -> None:
        merged = self.merged()
        if self.rank == 0:
            point = self.points[0]
            samples = self._running_samples(point, n_images)
            result = estimate(point, *self.moments_of(point, merged), final=False, samples=samples)
            if result is not None:
                self.record(result, n_images, keep=keep)

    def _running_samples(self, point: GridPoint, n_images: int) -> tuple | None:
        """The rows of the readout sample filled after ``n_images`` per class, for a running
        estimate in one process (ranks merge their rows only at the end); ``None`` below 100."""
        rows = min(self.state.sample_rows, n_images)
        if self.fabric.world_size != 1 or rows < 100:
            return None
        sample = self.state.readout_sample
        absent, present = sample.get(point.absent_key), sample.get(point.present_key)
        if absent is None:
            return None
        return absent[:rows], None if present is None else present[:rows]

    def record(self, result, n_images: int, *, keep: bool) -> None:
        """A running estimate to TensorBoard, and to ``/convergence`` when ``keep``."""
        record_estimate(self.logger, self.state.history, result, n_images,
                        images=self.images(n_images), wall_s=self.elapsed(), keep=keep)  # fmt: skip

    def elapsed(self) -> float:
        start, offset = self._wall
        return offset + time.perf_counter() - start

    # ------------------------------------------------------------------ checkpoints
    def _stop_requested(self, interrupt: DeferredInterrupt, step: int) -> bool:
        """Ctrl-C seen by any rank stops every rank after the same step, so that their
        checkpoints resume together (the merges at evaluation points need every rank).

        With several ranks each step sums the ranks' flags and reads the sum of the step
        before: reading a device value waits for the work queued before it, and this way the
        device still holds the step just queued (a stop comes one step later).
        """
        if self.fabric.world_size == 1:
            return interrupt.requested
        flag = self._stop_flags[step % 2 : step % 2 + 1]  # not the one whose sum is in flight
        flag.fill_(1.0 if interrupt.requested else 0.0)
        previous, self._stop_sum = self._stop_sum, self.fabric.all_reduce(flag, reduce_op="sum")
        return previous is not None and bool(previous.item() > 0)

    def _agreed(self, state: dict | None) -> dict | None:
        """The checkpoint to resume from only if every rank has one for the same step; a rank
        whose checkpoint was missing or damaged restarts all of them from zero."""
        if self.fabric.world_size == 1:
            return state
        step = -1.0 if state is None else float(state["next_step"])
        steps = self.fabric.all_gather(torch.tensor([step], device=self.device)).reshape(-1)
        if bool((steps < 0).any()) or bool((steps != steps[0]).any()):
            if self.rank == 0 and bool((steps >= 0).any()):
                log.warning("the ranks' checkpoints do not match (steps %s); restarting from "
                            "zero", steps.tolist())  # fmt: skip
            return None
        return state

    def _resume(self) -> None:
        if self.in_memory or not self.settings.resume or self.settings.force:
            return
        state = self._agreed(load_checkpoint(self.checkpoint, fingerprint=self.key))
        if state is not None:
            self.state.load_state_dict(state)
            if self.rank == 0:
                log.info(
                    "resuming %s from step %d of %d",
                    self.checkpoint.parent.parent,
                    self.state.next_step,
                    self.schedule.n_steps,
                )

    def _save(self, next_step: int) -> None:
        verify_inputs(self.points)  # never a checkpoint of moments from an edited file
        self.state.timing["total_s"] = self.elapsed()
        self.state.next_step = next_step
        save_checkpoint(self.checkpoint, self.state.state_dict(), fingerprint=self.key)

    def _progress(self):
        if self.rank != 0 or not self.settings.progress:
            return None
        from tqdm.auto import tqdm

        start = self.state.next_step
        first = self.kind.label(self.points[0].observer.name)
        return tqdm(  # counts images of both classes, as the log and TensorBoard do
            total=self.images(self.schedule.n_images),
            initial=self.images(self.schedule.images_after(start - 1)) if start else 0,
            unit="img",
            desc=first if len(self.points) == 1 else f"{first} × {len(self.points)}",
        )


@dataclass
class StreamedPass:
    """What a finished streaming pass hands on to the estimates and the outputs: the merged
    moments of every stream, the readout sample of each (rows of the interval's sample), the
    images each class holds, the pass's state (timing, sample images, ``/convergence``
    history, block records), its logger and its wall clock."""

    moments: dict[str, Any]
    readout_sample: dict[str, torch.Tensor]
    class_sizes: dict[str, int | None]
    state: StreamState
    logger: RunLogger
    n_images: int
    elapsed: Callable[[], float]

    def moments_of(self, point: GridPoint) -> Moments:
        """A point's training moments and readout samples (:class:`~torchstereo.experiment
        .Moments`; a class that holds fewer images than the sample has filled fewer rows)."""
        kept = []
        for key, cls in ((point.absent_key, "absent"), (point.present_key, "present")):
            rows, size = self.readout_sample.get(key), self.class_sizes.get(cls)
            kept.append(rows if rows is None or size is None else rows[:size])
        absent, present = self.moments[point.absent_key], self.moments.get(point.present_key)
        return Moments(absent, present, *kept)

    def images(self, per_class: int | None = None) -> int:
        """Images of both classes after ``per_class`` per class (all of the pass's by
        default), counted as the loop counts them."""
        return images_of_both(self.class_sizes, self.n_images if per_class is None else per_class)

    def record(self, result, *, keep: bool, wall_s: float) -> None:
        """The final estimate as the last running one (TensorBoard, ``/convergence``)."""
        record_estimate(self.logger, self.state.history, result, self.n_images,
                        images=self.images(), wall_s=wall_s, keep=keep)  # fmt: skip


def images_of_both(class_sizes: dict[str, int | None], per_class: int) -> int:
    """Images of the classes of ``class_sizes`` after ``per_class`` per class (every
    throughput counts them so): ``per_class`` of each, or all a smaller class holds."""
    sizes = class_sizes.values()
    return sum(per_class if size is None else min(per_class, size) for size in sizes)


def record_estimate(
    logger: RunLogger, history: dict, result, n_images: int, *, images: int, wall_s: float,
    keep: bool,
) -> None:  # fmt: skip
    """A running estimate to TensorBoard, and to the ``/convergence`` history when ``keep``;
    the throughput is of ``images`` (both classes) per second of ``wall_s``."""
    logger.snr(result, n_images)
    logger.scalars({"throughput/images_per_s": images / max(wall_s, 1e-12)}, n_images)
    if keep:
        values = (n_images, result.snr, result.ci_low, result.ci_high)
        for name, value in zip(("n_images", "snr", "ci_low", "ci_high"), values):
            history[name].append(float(value))


def class_sizes(observer, classes) -> dict[str, int | None]:
    """Images each class holds for the observer: ``None`` for a simulated background (as many
    as asked), the size of its part for given images, the volumes per block of stored ones."""
    background = observer.background
    if getattr(observer, "part", None) is not None:
        return {cls: background.part(observer.part, cls).size for cls in classes}
    held = getattr(background, "n_per_stream", None)
    return dict.fromkeys(classes, None if held is None else int(held))


class StepsInterrupted(Exception):
    """Ctrl-C stopped the loop after a whole step, with the checkpoint saved.

    Not a ``KeyboardInterrupt`` on purpose: a spawned rank that ends with one exits as if it
    had succeeded (``torch.multiprocessing`` treats it as the parent's doing), and the parent
    would then wait for a result forever; this exception reaches the parent instead."""


def verify_inputs(points: list[GridPoint]) -> None:
    """Refuse, in one ``ConfigError``, input files edited since the run took their fingerprint
    (the backgrounds' ``verify_unchanged``: stored volumes, given images), so that no result or
    checkpoint mixes two versions of the data under the first one's fingerprint."""
    backgrounds = {id(p.observer.background): p.observer.background for p in points}
    for background in backgrounds.values():
        check = getattr(background, "verify_unchanged", None)
        if check is not None:
            check()


class DeferredInterrupt:
    """Turn Ctrl-C, SIGTERM and SIGHUP into a flag checked between steps, so the checkpoint
    written on interrupt holds whole steps only (a step updates both classes' moments). Batch
    schedulers stop a job with SIGTERM, and a closed terminal sends SIGHUP: both save the run
    as Ctrl-C does. A second signal stops at once. The signal that asked last is
    :attr:`last_signal` (the command line exits with 128 + its number)."""

    #: The number of the last signal that asked a run to stop (SIGINT when none did).
    last_signal: int = 2

    def __init__(self) -> None:
        import threading

        self.requested = False
        self._previous: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for number in _stop_signals():
                self._previous[number] = signal.signal(number, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:  # a second signal stops at once
            raise KeyboardInterrupt
        self.requested = True
        DeferredInterrupt.last_signal = int(signum)

    def restore(self) -> None:
        for number, previous in self._previous.items():
            signal.signal(number, previous)
        self._previous = {}


class _NoDeferral:
    """A pass in memory: signals keep their handlers, and nothing asks the loop to stop."""

    requested = False

    def restore(self) -> None:
        return None


def _stop_signals() -> list[int]:
    """SIGINT, SIGTERM and, where the platform has it, SIGHUP."""
    numbers = [signal.SIGINT, signal.SIGTERM]
    if hasattr(signal, "SIGHUP"):
        numbers.append(signal.SIGHUP)
    return numbers

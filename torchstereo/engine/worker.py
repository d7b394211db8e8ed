"""One rank of a sampled run: train the readout if needed, stream, estimate, write."""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from torchstereo.engine import outputs
from torchstereo.engine.estimate import sample_rows
from torchstereo.engine.loop import (
    DeferredInterrupt,
    JackknifePass,
    StepsInterrupted,
    StreamedPass,
    StreamingLoop,
    verify_inputs,
)
from torchstereo.engine.points import GridPoint
from torchstereo.io.tensorboard import RunLogger
from torchstereo.settings import RunSettings
from torchstereo.volumes.base import has_part

log = logging.getLogger("torchstereo")


class RunPlan:
    """What every rank needs: the built grid points, the run's settings and its folder.

    A plain object on purpose: Fabric's launcher walks dataclasses and collections passed to
    it (to unshare modules) and refuses the frozen dataclasses of the configs inside."""

    def __init__(
        self,
        points: list[GridPoint],
        settings: RunSettings,
        out: Path,
        log_files: list[str] = (),
        swept: dict[str, str] | None = None,
        *,
        run_fingerprint: str,
    ) -> None:
        self.points, self.settings, self.out = points, settings, out
        self.run_fingerprint = run_fingerprint
        self.log_files = list(log_files)
        self.swept = dict(swept or {})  # the job's varied keys, for the SNR lines


def stream_points(fabric: Any, plan: RunPlan) -> outputs.RunResult | None:
    """The streaming pass of this rank over every point; rank 0 returns the result (a sweep's
    holds the per-point SNRs), other ranks ``None``."""
    points, settings, out = plan.points, plan.settings, plan.out
    outputs.attach_logs(plan.log_files, fabric.global_rank)
    guard = DeferredInterrupt()  # a Ctrl-C before the loop starts ends this rank cleanly too
    try:
        for point in points:
            point.observer.to(fabric.device)
        if points[0].observer.needs_training:
            from torchstereo.engine.training import fit_streamed

            fit_streamed(fabric, points[0], out)
        if guard.requested:
            raise StepsInterrupted(f"rank {fabric.global_rank} stopped before the main pass")
    finally:
        guard.restore()
    single = len(points) == 1
    enabled = fabric.global_rank == 0 and single and bool(settings.tensorboard)
    logger = RunLogger(out / "tensorboard", enabled=enabled)
    try:
        rows = sample_rows(points, settings.n_images)
        loop = StreamingLoop(
            fabric, points, settings, out, run_fingerprint=plan.run_fingerprint, logger=logger,
            sample_rows=rows,
        )  # fmt: skip
        streamed = loop.run()
        try:
            jackknife = jackknife_pass(fabric, plan, streamed.moments)
            started = time.perf_counter()
            results = (
                [finish_point(point, streamed, settings, jackknife, swept=plan.swept, single=single)
                 for point in points]
                if loop.rank == 0
                else []
            )  # fmt: skip
        except BaseException:
            if fabric.world_size == 1:  # (several ranks saved theirs at the end of the pass)
                try:
                    loop.save_final()
                except OSError as full:  # a full disk, a file-size limit: report the first
                    log.warning("the final checkpoint was not saved either: %s", full)
            raise
        if loop.rank == 0:
            outputs.log_estimates_done(len(points), time.perf_counter() - started)
    finally:
        logger.close()
    fabric.barrier()  # every rank has saved its last checkpoint and rank 0 its results
    if fabric.global_rank != 0:
        return None
    return results[0] if single else outputs.sweep_result(out, results)


def jackknife_pass(fabric: Any, plan: RunPlan, merged: dict) -> StreamedPass | None:
    """With ``jackknife_blocks = G``: a second pass over the same images, block by block, that
    estimates every point on the totals without each block (the images are regenerated from
    (seed, class, index), so nothing of the first pass is kept but its totals)."""
    blocks = int(plan.settings.jackknife_blocks or 0)
    if not blocks:
        return None
    settings = plan.settings.replace(paired_blocks=blocks, report_at=())
    second = StreamingLoop(
        fabric, plan.points, settings, plan.out, run_fingerprint=plan.run_fingerprint,
        kind=JackknifePass(totals=merged),
    )  # fmt: skip
    return second.run()


def finish_point(
    point: GridPoint,
    streamed: StreamedPass,
    settings: RunSettings,
    jackknife: StreamedPass | None = None,
    *,
    swept: dict[str, str] | None = None,
    single: bool = True,
) -> outputs.RunResult:
    """The final estimate of one point from a finished pass (the
    :class:`~torchstereo.experiment.Experiment` on the pass's moments), its results.h5,
    TensorBoard and log line (``swept``: the other keys that name the point there,
    :func:`~torchstereo.engine.outputs.swept_keys`; ``single``: the run's only point, whose
    TensorBoard is the pass's)."""
    from torchstereo.experiment import Experiment

    state = streamed.state
    start = time.perf_counter()
    experiment = Experiment(point, seed=settings.seed, batch_size=settings.batch_size)
    moments = streamed.moments_of(point)
    result = experiment.estimate(moments)
    influence = influence_group(result, experiment.influence(result, moments))
    loop_seconds = state.timing["total_s"]
    images = streamed.images()  # both classes, each image once in a sweep
    timing = dict(state.timing, estimate_s=time.perf_counter() - start)
    timing["wall_s"] = streamed.elapsed()
    timing["images_per_s"] = images / max(timing["wall_s"], 1e-12)
    timing["loop_images_per_s"] = images / max(loop_seconds, 1e-12)
    if single:
        streamed.record(result, keep=bool(settings.report_at), wall_s=timing["wall_s"])
    groups = {} if influence is None else {"influence": influence}
    if has_part(point.observer.background, "test"):
        groups["decision"] = decision_pass(experiment, point, result, timing, settings)
    result = outputs.expand_identical_views(point.observer, result)
    samples = {
        "absent": state.samples.get(point.absent_key),
        "present": state.samples.get(point.present_key),
    }
    datasets = outputs.sampled_datasets(point, moments.absent, moments.present, result, samples)
    if single and state.history["n_images"]:
        groups["convergence"] = state.history
    if state.blocks is not None:
        groups["blocks"] = state.block_record[point.name]
    if jackknife is not None:
        groups["jackknife"] = jackknife.state.block_record[point.name]
        timing["jackknife_s"] = jackknife.state.timing["total_s"]
    verify_inputs([point])  # the inputs read are those the fingerprint names, or nothing is written
    # results.h5 is written on a second thread while TensorBoard is logged (its write and
    # digests leave the interpreter free), except where TensorBoard reads it back (test images)
    with ThreadPoolExecutor(max_workers=1) as writer:
        writing = writer.submit(
            outputs.write_point, point, result, datasets=datasets, timing=timing, groups=groups
        )
        if "decision" in groups:
            writing.result()
        if single:
            outputs.log_tensorboard(streamed.logger, point, result, datasets)
        else:
            with RunLogger(point.out / "tensorboard", enabled=bool(settings.tensorboard)) as own:
                own.snr(result, settings.n_images)
                outputs.log_tensorboard(own, point, result, datasets)
        path = writing.result()
    label = outputs.point_label(point.cfg, swept)
    outputs.log_result(
        label,
        result,
        estimate_s=timing["estimate_s"],
        images=images,
        loop_s=loop_seconds,
        wall_s=timing["wall_s"],
    )
    if "decision" in groups:
        log_decision(label, groups["decision"], result)
    return outputs.RunResult(path=path, snr=outputs.snr_attrs(result), timing=timing)


def influence_group(result, influence: tuple | None) -> dict | None:
    """The ``/influence`` group: the relative influence on T̂ of each sampled image of each
    class (:meth:`~torchstereo.experiment.Experiment.influence`), from which the report pairs
    the gains of points that saw the same images; ``None`` without a sample."""
    if influence is None:
        return None
    group = {"absent": influence[0], "@n_absent": result.n_absent}
    if influence[1] is not None:
        group.update({"present": influence[1], "@n_present": result.n_present})
    return group


def decision_pass(
    experiment, point: GridPoint, result, timing: dict, settings: RunSettings
) -> dict:
    """Given images: the template applied to every test image (the ``/decision`` group)."""
    from torchstereo.images.decision import decision_group

    start = time.perf_counter()
    decided = experiment.decide(
        result.template, level=point.estimator.level, interval=settings.auc_interval
    )
    group = decision_group(point, decided)
    timing["decision_s"] = time.perf_counter() - start
    return group


def log_decision(label: str, group: dict, result) -> None:
    import logging

    logging.getLogger("torchstereo").info(
        "%s: empirical AUC = %.4f [%.4f, %.4f] (%s, %g%%) on %d + %d test images (%s); "
        "Φ(SNR/√2) = %.4f",
        label,
        group["@auc"],
        group["@ci_low"],
        group["@ci_high"],
        group["@interval"],
        100 * group["@level"],
        group["@n_absent"],
        group["@n_present"],
        group["@split"],
        result.auc,
    )

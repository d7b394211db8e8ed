"""One rank of a sampled run: train the readout if needed, stream, estimate, write."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from torchstereo.engine import outputs
from torchstereo.engine.estimate import estimate, sample_rows
from torchstereo.engine.loop import (
    DeferredInterrupt,
    StepsInterrupted,
    StreamingLoop,
    verify_inputs,
)
from torchstereo.engine.points import GridPoint
from torchstereo.io.tensorboard import RunLogger
from torchstereo.settings import RunSettings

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
    points, cfg, out = plan.points, plan.settings, plan.out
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
    enabled = fabric.global_rank == 0 and single and bool(cfg.tensorboard)
    logger = RunLogger(out / "tensorboard", enabled=enabled)
    try:
        rows = sample_rows(points, cfg.n_images)
        loop = StreamingLoop(
            fabric, points, cfg, out, run_fingerprint=plan.run_fingerprint, logger=logger,
            sample_rows=rows,
        )  # fmt: skip
        merged = loop.run()
        try:
            jackknife = jackknife_pass(fabric, plan, merged)
            started = time.perf_counter()
            results = (
                [finish_point(loop, point, merged, jackknife, swept=plan.swept) for point in points]
                if loop.rank == 0
                else []
            )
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


def jackknife_pass(fabric: Any, plan: RunPlan, merged: dict) -> StreamingLoop | None:
    """With ``jackknife_blocks = G``: a second pass over the same images, block by block, that
    estimates every point on the totals without each block (the images are regenerated from
    (seed, class, index), so nothing of the first pass is kept but its totals)."""
    blocks = int(plan.settings.jackknife_blocks or 0)
    if not blocks:
        return None
    settings = plan.settings.replace(paired_blocks=blocks, report_at=())
    second = StreamingLoop(
        fabric, plan.points, settings, plan.out, run_fingerprint=plan.run_fingerprint,
        tag="jackknife-", evaluate=False, leave_out_of=merged,
    )  # fmt: skip
    second.run()
    return second


def finish_point(
    loop: StreamingLoop,
    point: GridPoint,
    merged: dict,
    jackknife: StreamingLoop | None = None,
    *,
    swept: dict[str, str] | None = None,
) -> outputs.RunResult:
    """The final estimate of one point, its results.h5, TensorBoard and log line (``swept``:
    the other keys that name the point there, :func:`~torchstereo.engine.outputs.swept_keys`)."""
    cfg, state, single = loop.cfg, loop.state, len(loop.points) == 1
    start = time.perf_counter()
    absent, present = loop.moments_of(point, merged)
    readout = loop.samples_of(point)
    result = estimate(point, absent, present, final=True, samples=readout)
    influence = influence_group(result, absent, present, readout)  # in the accumulated space
    loop_seconds = state.timing["total_s"]
    images = loop.images(cfg.n_images)  # both classes, each image once in a sweep
    timing = dict(state.timing, estimate_s=time.perf_counter() - start)
    timing["wall_s"] = loop.elapsed()
    timing["images_per_s"] = images / max(timing["wall_s"], 1e-12)
    timing["loop_images_per_s"] = images / max(loop_seconds, 1e-12)
    if single:
        loop.record(result, cfg.n_images, keep=bool(cfg.report_at), wall_s=timing["wall_s"])
    groups = {} if influence is None else {"influence": influence}
    if point.observer.background.test_streams is not None:
        groups["decision"] = decision_pass(point, result, timing, cfg)
    result = outputs.expand_identical_views(point.observer, result)
    samples = {
        "absent": state.samples.get(point.absent_key),
        "present": state.samples.get(point.present_key),
    }
    datasets = outputs.sampled_datasets(point, absent, present, result, samples)
    if single and state.history["n_images"]:
        groups["convergence"] = state.history
    if state.blocks is not None:
        groups["blocks"] = state.block_record[point.name]
    if jackknife is not None:
        groups["jackknife"] = jackknife.state.block_record[point.name]
        timing["jackknife_s"] = jackknife.state.timing["total_s"]
    verify_inputs([point])  # the inputs read are those the fingerprint names, or nothing is written
    path = outputs.write_point(point, result, datasets=datasets, timing=timing, groups=groups)
    if single:
        outputs.log_tensorboard(loop.logger, point, result, datasets)
    else:
        with RunLogger(point.out / "tensorboard", enabled=bool(cfg.tensorboard)) as own:
            own.snr(result, cfg.n_images)
            outputs.log_tensorboard(own, point, result, datasets)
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


def influence_group(result, absent, present, samples) -> dict | None:
    """The ``/influence`` group: the relative influence on T̂ of each sampled image of each
    class (torchstereo.stats.influence_per_image), from which the report pairs the gains of
    points that saw the same images; ``None`` without a sample."""
    from torchstereo.stats import influence_per_image

    if samples is None or samples[0] is None:
        return None
    values = influence_per_image(result, absent, present, *samples)
    if values is None:
        return None
    group = {"absent": values[0].cpu().numpy(), "@n_absent": result.n_absent}
    if values[1] is not None:
        group.update({"present": values[1].cpu().numpy(), "@n_present": result.n_present})
    return group


def decision_pass(point: GridPoint, result, timing: dict, settings: RunSettings) -> dict:
    """Given images: the template applied to every test image (the ``/decision`` group)."""
    from torchstereo.images.decision import decision_group

    start = time.perf_counter()
    group = decision_group(
        point, result, level=point.estimator.level, interval=settings.auc_interval,
        seed=settings.seed, batch_size=settings.batch_size,
    )  # fmt: skip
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

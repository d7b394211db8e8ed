"""``run(cfg)``: one observer experiment, end to end (paper Fig. 4 in one process group).

config ─► Observer (volumes b, s ─► S ─► T ─► readout) ─► streaming moments ─► estimator ─► results

The same function backs the command line (``python -m torchstereo``), notebooks and tests. It
validates the configuration and builds every Observer once (:func:`~torchstereo.engine.grid
.build_points`), then either computes the analytic observer (Δ and K known) or launches the
streaming pass on Lightning Fabric (``fabric`` config group): each rank generates, renders and
accumulates its share of the image indices on its device, and the float64 moments are merged
exactly in rank order, so the result does not depend on the number of processes or the batch
size beyond round-off. Images are streamed, never all held.

Resume: each rank checkpoints its moments every ``checkpoint_every`` batches (and on Ctrl-C)
atomically under ``<run dir>/checkpoints``; a restart in the same run folder with the same
configuration continues from there and ends with bit-identical moments. The checkpoints are
removed once the results are written, unless ``keep_checkpoints=true``. A run folder that
already holds a complete ``results.h5`` is returned as it is unless ``force=true``; one run at
a time holds a folder (:class:`~torchstereo.engine.lock.RunFolderLock`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
from pathlib import Path

from omegaconf import DictConfig

from torchstereo.config import ConfigError, instantiate_node
from torchstereo.engine.grid import build_points
from torchstereo.engine.lock import RunFolderLock, launches_ranks
from torchstereo.engine.outputs import (
    RunResult,
    fingerprint,
    log_files,
    log_stored,
    point_label,
    sweep_result,
    swept_keys,
)
from torchstereo.engine.points import GridPoint
from torchstereo.io.checkpoint import remove_checkpoints
from torchstereo.io.results import ResultsError, is_complete, read_results
from torchstereo.settings import RunSettings

__all__ = ["RunInterrupted", "RunResult", "default_output_dir", "fingerprint", "run"]

log = logging.getLogger("torchstereo")


def run(
    cfg: DictConfig, *, output_dir: str | os.PathLike | None = None, stages: dict | None = None
) -> RunResult | None:
    """Run the observer experiment described by ``cfg`` and write its run folder.

    ``output_dir`` (or ``cfg.output_dir``) is the run folder; the command line passes Hydra's.
    Without either it is :func:`default_output_dir`, named by the configuration's fingerprint,
    so that two different configurations never share a folder.
    With ``cfg.sweep`` (lists of ``beta`` and ``amplitude``) every grid point gets a subfolder
    with its own ``results.h5``, computed in one pass over the images. Returns the rank-0
    :class:`RunResult` (a sweep's holds a dict of per-point SNR attributes); other ranks of a
    script-launched run get ``None``. ``stages`` replaces built stages of every point
    (``{"background": UserImages(...)}``: images given as arrays, :func:`torchstereo.observe`).
    A configuration that cannot run raises
    :class:`~torchstereo.config.ConfigError` before any image is generated.
    """
    out = Path(output_dir or cfg.get("output_dir") or default_output_dir(cfg))
    points = build_points(cfg, out, stages=stages)
    swept = swept_keys()
    with RunFolderLock(out) if launches_ranks() else contextlib.nullcontext():
        if not cfg.force:
            finished = [_finished(point) for point in points]
            if all(finished):
                log.info("%s already holds this finished run; set force=true to recompute", out)
                for point, stored in zip(points, finished):
                    log_stored(point_label(point.cfg, swept), stored.path, stored.snr)
                return _summary(out, finished)
        from torchstereo.engine.checks import run_summary

        settings = RunSettings.from_config(cfg)
        log.info(run_summary(settings, cfg.get("fabric") or {}, points, out))
        if not points[0].estimator.classes:
            from torchstereo.engine.analytic import run_analytic

            return _summary(out, [run_analytic(point, settings, swept) for point in points])
        from torchstereo.engine.worker import RunPlan, stream_points

        fabric = instantiate_node(cfg.fabric)
        run_key = fingerprint(cfg, points[0].observer.content_fingerprint)
        plan = RunPlan(points, settings, out, log_files(), swept=swept, run_fingerprint=run_key)
        with interruptible(out):
            result = fabric.launch(stream_points, plan)
        if result is not None and not cfg.get("keep_checkpoints", False):
            remove_checkpoints(out)
        return result


def default_output_dir(cfg: DictConfig) -> Path:
    """``outputs/<observer>/config-<fingerprint>``: the run folder of ``run(cfg)`` called
    without one. The command line names its folders by the overrides that differ from the
    defaults; a Python caller has no overrides, so the fingerprint of everything that decides
    the numbers (:func:`~torchstereo.engine.outputs.fingerprint`) names the folder instead: the
    same configuration finds its finished run again, and no other configuration collides."""
    return Path("outputs") / str(cfg.observer.name) / f"config-{fingerprint(cfg)}"


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM, SIGHUP) stopped a run after its ranks saved their checkpoints; a
    rerun resumes. ``signal_number`` is the signal's number (2 for Ctrl-C)."""

    def __init__(self, message: str, signal_number: int = 2) -> None:
        super().__init__(message)
        self.signal_number = int(signal_number)


@contextlib.contextmanager
def interruptible(out: Path):
    """Ctrl-C during a run: every rank finishes its step and checkpoints (the loop defers the
    signal), then one :class:`RunInterrupted` says where, instead of a traceback per rank."""
    from torchstereo.engine.loop import DeferredInterrupt, StepsInterrupted

    interrupt = DeferredInterrupt()  # this process waits for its ranks to save
    DeferredInterrupt.last_signal = signal.SIGINT
    try:
        yield
    except BaseException as error:
        stopped = isinstance(error, KeyboardInterrupt | StepsInterrupted)
        if interrupt.requested or stopped or "StepsInterrupted" in str(error):
            number = DeferredInterrupt.last_signal
            raise RunInterrupted(
                f"interrupted: checkpoints saved in {out / 'checkpoints'}; run the same "
                f"command again to resume (stopped by {signal.Signals(number).name})",
                number,
            ) from None
        raise
    finally:
        interrupt.restore()


def _summary(out: Path, results: list[RunResult]) -> RunResult:
    return results[0] if len(results) == 1 else sweep_result(out, results)


#: The ``/snr`` attributes a read-back needs (its SNR line, :func:`~torchstereo.engine.outputs
#: .snr_text`), and the root ones.
READ_BACK = {
    "": ("fingerprint",),
    "snr": ("snr", "ci_low", "ci_high", "level", "rank", "p", "estimator"),
}


def _finished(point: GridPoint) -> RunResult | None:
    """The stored result of a finished point, ``None`` if there is none; refuses a folder that
    holds the result of another configuration.

    A finished results.h5 is trusted only when it passes its checksum
    (docs/design.md, Results file). A file that fails it, lacks ``/snr``, ``/timing`` or an
    attribute the read-back needs (:data:`READ_BACK`), declares an absurd size, or was written
    before files carried a checksum, is recomputed, after one warning line naming the file and
    why."""
    path = point.out / "results.h5"
    if not is_complete(path):
        return None
    try:
        stored = read_results(path, datasets=False, require=READ_BACK)
    except (ResultsError, OSError, KeyError) as error:
        log.warning("%s; recomputing it", error)
        return None
    if stored["attrs"].get("fingerprint") != point.fingerprint:
        raise ConfigError(
            f"{point.out} holds a finished run of another configuration or of other input "
            "data; choose another run folder (run(cfg, output_dir=...) in Python, "
            "hydra.run.dir=... on the command line) or set force=true to overwrite it"
        )
    if "checksum" not in stored["attrs"]:
        log.warning(
            "%s: written without a checksum (by an older torchstereo), so it cannot be trusted "
            "as it is; recomputing it",
            path,
        )
        return None
    return RunResult(path=path, snr=stored["snr"], timing=stored["timing"])

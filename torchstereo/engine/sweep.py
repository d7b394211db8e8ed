"""Every job of a Hydra ``-m`` sweep checked before the first one runs (a Hydra callback)."""

from __future__ import annotations

import logging
import re
import sys
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

log = logging.getLogger("torchstereo")


def sweep_jobs(config: DictConfig) -> list[list[str]] | None:
    """The overrides of every job of the basic sweeper's sweep (the sweeper's ``params`` and
    the command line), or ``None`` for another sweeper, whose jobs are not known up front."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    sweeper = config.hydra.sweeper
    if not str(sweeper.get("_target_", "")).endswith("BasicSweeper"):
        return None
    params = [f"{key}={value}" for key, value in (sweeper.get("params") or {}).items()]
    parsed = OverridesParser.create().parse_overrides(params + list(config.hydra.overrides.task))
    return [list(job) for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def check_job(config: DictConfig, number: int, overrides: list[str]) -> str:
    """Compose job ``number`` of the sweep once, make every check a run makes before any work,
    and return its run folder, as the launcher will name it (the sweep's folder and the job's
    ``hydra.sweep.subdir``, with the job's number set)."""
    import os

    from hydra import compose
    from omegaconf import OmegaConf, open_dict

    from torchstereo.config import check_added_keys
    from torchstereo.engine.grid import build_points

    hydra_overrides = OmegaConf.to_container(config.hydra.overrides.hydra, resolve=False)
    cfg = compose(config_name="config", overrides=hydra_overrides + list(overrides),
                  return_hydra_config=True)  # fmt: skip
    with open_dict(cfg):
        cfg.hydra.job.id = number
        cfg.hydra.job.num = number
        folder = os.path.join(str(config.hydra.sweep.dir), str(cfg.hydra.sweep.subdir))
        del cfg["hydra"]  # what the job's task function gets
    check_added_keys(cfg, overrides)
    build_points(cfg)
    return folder


class CheckSweep(Callback):
    """A bad value in any job of a sweep stops the sweep before its first job, in one line.
    Every run locks its folder before Hydra writes its files there: a single run when it
    starts, a sweep every job's folder before the first job (a locked-out second sweep then
    writes nothing, not even ``.hydra/`` of a job the first one is running). The sweep's
    folder is named by the whole sweep's overrides, the same for every job."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from torchstereo.engine.lock import claim_or_exit

        claim_or_exit(config.hydra.run.dir, config)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from torchstereo.config import ConfigError
        from torchstereo.engine.lock import claim_or_exit

        fix_sweep_dir(config)
        jobs = sweep_jobs(config)
        if jobs is None:
            return
        folders = []
        for number, overrides in enumerate(jobs):
            try:
                folders.append(check_job(config, number, overrides))
            except Exception as error:  # whatever a job's check raises, no job has run yet
                what = "" if isinstance(error, ConfigError) else f"{type(error).__name__}: "
                print(
                    f"torchstereo: configuration error in sweep job #{number} "
                    f"({' '.join(overrides)}), nothing was run: {what}{error}",
                    file=sys.stderr,
                )
                raise SystemExit(2) from None
        for folder in folders:  # once every job has passed: a refused sweep makes no folder
            claim_or_exit(folder)
        log.info("checked the %d jobs of the sweep", len(jobs))


def fix_sweep_dir(config: DictConfig) -> None:
    """Give every job the sweep's folder as resolved from the whole sweep's overrides.

    The launcher composes each job's configuration again, with the job's own overrides in
    ``hydra.overrides.task``, so ``hydra.sweep.dir`` would name a folder per job; a Hydra
    override of ``hydra.sweep.dir`` (which the launcher passes to every job) holds it fixed.
    """
    from omegaconf import open_dict, read_write

    folder = str(config.hydra.sweep.dir)
    with read_write(config.hydra), open_dict(config.hydra):
        config.hydra.overrides.hydra.append(f"hydra.sweep.dir={quoted_value(folder)}")


def quoted_value(text: str) -> str:
    """``text`` as a quoted value of Hydra's override grammar that reads back as ``text``: a
    quote and an interpolation ``${`` are escaped, with the backslashes before them, and so
    are backslashes at the end."""
    escaped = re.sub(r"(\\*)(\$\{|')", lambda m: m.group(1) * 2 + "\\" + m.group(2), text)
    escaped = re.sub(r"(\\+)$", lambda m: m.group(1) * 2, escaped)
    return f"'{escaped}'"

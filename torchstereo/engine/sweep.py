"""Every job of a Hydra ``-m`` sweep checked before the first one runs (a Hydra callback)."""

from __future__ import annotations

import logging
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


def check_job(overrides: list[str]) -> None:
    """Compose one job's configuration and make every check a run makes before any work."""
    from hydra import compose

    from torchstereo.config import check_added_keys
    from torchstereo.engine.grid import build_points

    cfg = compose(config_name="config", overrides=overrides)
    check_added_keys(cfg, overrides)
    build_points(cfg)


class CheckSweep(Callback):
    """A bad value in any job of a sweep stops the sweep before its first job, in one line;
    the sweep's folder is named by the whole sweep's overrides (the same for every job). A
    single run locks its folder before Hydra writes its files there."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from torchstereo.engine.lock import claim_or_exit

        claim_or_exit(config.hydra.run.dir, config)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from torchstereo import config as settings
        from torchstereo.config import ConfigError

        settings.current_sweep_name = settings.sweep_name(config.hydra.overrides.task)
        jobs = sweep_jobs(config)
        if jobs is None:
            return
        for number, overrides in enumerate(jobs):
            try:
                check_job(overrides)
            except Exception as error:  # whatever a job's check raises, no job has run yet
                what = "" if isinstance(error, ConfigError) else f"{type(error).__name__}: "
                print(
                    f"torchstereo: configuration error in sweep job #{number} "
                    f"({' '.join(overrides)}), nothing was run: {what}{error}",
                    file=sys.stderr,
                )
                raise SystemExit(2) from None
        log.info("checked the %d jobs of the sweep", len(jobs))

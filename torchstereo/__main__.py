"""``python -m torchstereo [overrides]``: run one observer experiment (Hydra command line).

The installed command ``torchstereo`` is the same (and the one Hydra's shell tab completion
works with: ``eval "$(torchstereo -sc install=bash)"``). The configs are the packaged
``torchstereo.conf`` (``conf/`` of the checkout).

Examples::

    python -m torchstereo experiment=stereo_v_lumpy
    python -m torchstereo -m experiment=stereo_v_lumpy render.beta=0,10,20,30
    torchstereo observer=ideal2d_t background=lumpy
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from torchstereo.config import CONFIG_PATH, ConfigError
from torchstereo.docs import register_help_resolver

register_help_resolver()  # the generated parts of --help (conf/hydra/help/torchstereo.yaml)


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Run ``cfg`` in Hydra's run folder; returns the SNR (for sweepers) of a single run."""
    from hydra.core.hydra_config import HydraConfig

    from torchstereo.engine.lock import RunFolderBusyError
    from torchstereo.io import DiskFullError
    from torchstereo.runner import RunInterrupted, run

    try:
        result = run(cfg, output_dir=HydraConfig.get().runtime.output_dir)
    except ConfigError as error:
        print(f"torchstereo: configuration error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    except (RunFolderBusyError, DiskFullError) as error:
        print(f"torchstereo: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    except RunInterrupted as stop:
        print(f"torchstereo: {stop}", file=sys.stderr)
        raise SystemExit(128 + stop.signal_number) from None  # 130 for Ctrl-C, 143 SIGTERM
    if result is None or "snr" not in result.snr:  # other ranks, or a β × a′ sweep
        return None
    return float(result.snr["snr"])


if __name__ == "__main__":
    main()

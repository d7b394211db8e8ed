"""``python -m torchstereo.volumes OUT.h5 --background NAME --n N``: write simulated volumes.

Volumes 0 … N − 1 of a configured background (any ``conf/background`` entry; further
``key=value`` overrides as on the main command line, e.g. ``size=16``) go to an HDF5 file
that ``background=file background.path=OUT.h5`` reads back: a fixed data set to share, or a
stand-in for a user's own volumes.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchstereo.volumes", description=__doc__)
    parser.add_argument("out", help="HDF5 file to write (.h5, .hdf5 or .hdf)")
    parser.add_argument("--background", default="lumpy", help="conf/background entry")
    parser.add_argument("--n", type=int, required=True, help="number of volumes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stream", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. size=16")
    options = parser.parse_intermixed_args(argv)

    from hydra.utils import instantiate

    from torchstereo.config import ConfigError, compose
    from torchstereo.volumes import save_volumes

    try:
        cfg = compose([f"background={options.background}", *options.overrides])
        background = instantiate(cfg.background)
        path = save_volumes(
            options.out, background, options.n, seed=options.seed, stream=options.stream
        )
    except (ConfigError, ValueError) as error:
        print(f"torchstereo.volumes: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a full disk, a file-size limit, a folder that cannot be written
        print(f"torchstereo.volumes: {_write_error(error, options.out)}", file=sys.stderr)
        return 1
    print(path)
    return 0


def _write_error(error: OSError, out: str) -> str:
    """One line for a write the system refused."""
    from torchstereo.io._atomic import disk_full

    full = disk_full(error, out)
    if full is not None:
        return str(full)
    reason = error.strerror or str(error)
    return f"cannot write {error.filename or out}: {reason}"


if __name__ == "__main__":
    sys.exit(main())

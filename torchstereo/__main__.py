"""``python -m torchstereo [overrides]``: run one observer experiment (Hydra command line).

The installed command ``torchstereo`` is the same (and the one Hydra's shell tab completion
works with: ``eval "$(torchstereo -sc install=bash)"``). The configs are the packaged
``torchstereo.conf`` (``conf/`` of the checkout).

Examples::

    python -m torchstereo experiment=stereo_v_lumpy
    python -m torchstereo -m experiment=stereo_v_lumpy render.beta=0,10,20,30
    torchstereo observer=ideal2d_t background=lumpy

Every mistake ends in one line on stderr, never a traceback: a configuration that cannot run
(a misspelt key names the nearest one, ``did you mean render.beta?``) exits with code 2; a busy,
unwritable or full run folder, or a write the system refuses (a file-size limit), with 1.
Help and a refused configuration do not load torch, so that they answer at once.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import os
import re
import sys

import hydra
from omegaconf import DictConfig

from torchstereo.config import CONFIG_PATH, ConfigError
from torchstereo.docs import register_help_resolver

register_help_resolver()  # the generated parts of --help (conf/hydra/help/torchstereo.yaml)

#: Exit codes: a configuration that cannot run, and a run folder or file that cannot be used.
CONFIG_EXIT, FOLDER_EXIT = 2, 1
_FULL_ERROR = "HYDRA_FULL_ERROR"
_USER_FULL_ERROR = os.environ.get(_FULL_ERROR)


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    """Run ``cfg`` in Hydra's run folder; returns the SNR (for sweepers) of a single run."""
    _restore_environment()  # the run's own processes see the caller's environment
    from hydra.core.hydra_config import HydraConfig

    from torchstereo.config import check_added_keys

    hydra_cfg = HydraConfig.get()
    out = hydra_cfg.runtime.output_dir
    try:
        check_added_keys(cfg, hydra_cfg.overrides.task)
        if cfg.get("n_images") is not None:  # the values first, before torch is loaded
            from torchstereo.engine.checks import check_counts

            check_counts(cfg)
        if cfg.get("images") is not None:  # experiment=user_images: the images.* keys
            from torchstereo.engine.checks import check_given_images

            check_given_images(cfg.images)
        from torchstereo.engine.lock import RunFolderBusyError
        from torchstereo.io import DiskFullError
        from torchstereo.runner import RunInterrupted, run

        first = not os.path.exists(os.path.join(out, "results.h5"))
        result = run(cfg, output_dir=out)
    except ConfigError as error:
        _fail(f"configuration error: {error}", CONFIG_EXIT)
    except RunInterrupted as stop:
        print(f"torchstereo: {stop}", file=sys.stderr)
        raise SystemExit(128 + stop.signal_number) from None  # 130 for Ctrl-C, 143 SIGTERM
    except (RunFolderBusyError, DiskFullError) as error:
        advice = checkpoint_advice(out) if isinstance(error, DiskFullError) else ""
        _fail(f"{error}{advice}", FOLDER_EXIT)
    except (OSError, RuntimeError) as error:
        line = write_error(error)
        if line is None:
            raise
        _fail(line, FOLDER_EXIT)
    if result is None:  # other ranks
        return None
    if first and getattr(result, "path", None) is not None:
        print(f"torchstereo: results in {result.path}", file=sys.stderr)
    if "snr" not in result.snr:  # a β × a′ sweep
        return None
    return float(result.snr["snr"])


def main() -> None:
    """The command line (``python -m torchstereo``, the ``torchstereo`` script)."""
    if _USER_FULL_ERROR == "1":  # the caller asked for Hydra's tracebacks
        _hydra_main()
        return
    os.environ[_FULL_ERROR] = "1"  # Hydra's errors reach the handler below instead of stderr
    try:
        with _composed_once():
            _hydra_main()
    except BrokenPipeError:  # `--help | head`: the reader left
        _quiet_stdout()
    except Exception as error:
        try:
            line, code = hydra_error(error)
        except Exception:  # never a traceback from the message itself
            line, code = f"{type(error).__name__}: {_one_line(str(error))}", FOLDER_EXIT
        _fail(line, code)
    finally:
        _restore_environment()


#: Arguments that may set ``hydra.mode`` (an override, or a config outside the package's).
_MAY_SET_MODE = ("hydra.mode", "searchpath", "--config-dir", "-cd", "--config-path", "-cp")


@contextlib.contextmanager
def _composed_once():
    """Hydra composes the whole configuration twice per run: once only to read ``hydra.mode``,
    which no torchstereo config sets (tests/test_faults_cli.py checks it). Unless the command
    line may set it, the first composition is skipped (a third of a second of every run and
    every refusal); ``-m`` still chooses a sweep."""
    from hydra._internal.hydra import Hydra

    if any(flag in arg for arg in sys.argv[1:] for flag in _MAY_SET_MODE):
        yield
        return
    original = Hydra.get_mode
    Hydra.get_mode = lambda self, config_name, overrides: None
    try:
        yield
    finally:
        Hydra.get_mode = original


def _fail(line: str, code: int) -> None:
    print(f"torchstereo: {_one_line(line)}", file=sys.stderr)
    raise SystemExit(code) from None


def _restore_environment() -> None:
    if _USER_FULL_ERROR is None:
        os.environ.pop(_FULL_ERROR, None)
    else:
        os.environ[_FULL_ERROR] = _USER_FULL_ERROR


def _quiet_stdout() -> None:
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


# ---------------------------------------------------------------------- one line per mistake
_OVERRIDE_KEY = re.compile(
    r"Could not (?:override|append to config|delete from config)\b.*?'([^']+)'"
)


def hydra_error(error: BaseException) -> tuple[str, int]:
    """One line (and the exit code) for an error Hydra raised composing the configuration: a
    key no config has names the nearest one, a group option that does not exist the options."""
    from hydra.errors import (
        ConfigCompositionException,
        MissingConfigException,
        OverrideParseException,
    )

    text = str(error)
    if isinstance(error, MissingConfigException) and error.options:
        missing = str(error.missing_cfg_file or "")
        group, _, option = missing.rpartition("/")
        from difflib import get_close_matches

        near = get_close_matches(option, error.options, n=1)
        hint = f"; did you mean {group}={near[0]}?" if near else ""
        return (
            f"configuration error: {group} has no option {option!r}{hint} (options: "
            f"{', '.join(error.options)})",
            CONFIG_EXIT,
        )
    if isinstance(error, ConfigCompositionException | OverrideParseException):
        match = _OVERRIDE_KEY.search(text)
        if match is not None and "Could not override" in text:
            key = match.group(1)
            return f"configuration error: there is no key {key}{_suggest(key)}", CONFIG_EXIT
        return f"configuration error: {_one_line(text)}", CONFIG_EXIT
    line = write_error(error) if isinstance(error, OSError | RuntimeError) else None
    if line is not None:
        return line, FOLDER_EXIT
    if isinstance(error, ConfigError):
        return f"configuration error: {error}", CONFIG_EXIT
    return f"{type(error).__name__}: {_one_line(text)}", FOLDER_EXIT


def _one_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    lines = [line for line in lines if not line.startswith("Set the environment variable")]
    return "; ".join(lines)


def _suggest(key: str) -> str:
    """``"; did you mean …?"`` from the keys of the configuration this command line composes
    without its unknown keys (their overrides dropped one by one)."""
    from hydra.core.global_hydra import GlobalHydra

    from torchstereo.config import compose, config_keys, did_you_mean

    overrides = [a for a in sys.argv[1:] if "=" in a and not a.startswith("-")]
    overrides = [a for a in overrides if not a.lstrip("+~").startswith("hydra.")]
    overrides = [a for a in overrides if not _sweeps(a)]  # a -m value list composes no config
    dropped = {key}
    for _ in range(len(overrides) + 1):
        kept = [a for a in overrides if a.partition("=")[0].lstrip("+~") not in dropped]
        GlobalHydra.instance().clear()
        try:
            cfg = compose(kept)
        except Exception as error:
            match = _OVERRIDE_KEY.search(str(error))
            if match is None or match.group(1) in dropped:
                break
            dropped.add(match.group(1))
            continue
        return did_you_mean(key, config_keys(cfg))
    return ""


def _sweeps(override: str) -> bool:
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        return OverridesParser.create().parse_override(override).is_sweep_override()
    except Exception:  # an override Hydra cannot parse: leave it out as well
        return True


def write_error(error: BaseException) -> str | None:
    """One line for a write the system refused (a full disk, a file-size limit, a read-only
    folder, no permission), or ``None`` for any other error."""
    from torchstereo.io._atomic import disk_full

    path = getattr(error, "filename", None) or ""
    full = disk_full(error, path or "a file")
    if full is not None:
        return str(full)
    code = getattr(error, "errno", None)
    if code is None:
        quoted = re.search(r"errno = (\d+)", str(error))  # HDF5 quotes the system's error
        code = int(quoted.group(1)) if quoted else None
    where = f" {path}" if path else ""
    if code == errno.EFBIG:
        return (
            f"cannot write{where}: the file is larger than this shell's file-size limit "
            "(ulimit -f); raise the limit or write less (samples_to_save=0, tensorboard=false)"
        )
    if code in (errno.EROFS, errno.EACCES, errno.EPERM) and isinstance(error, OSError):
        what = "the file system is read-only" if code == errno.EROFS else "permission denied"
        return f"cannot write{where}: {what}; choose another run folder (hydra.run.dir=...)"
    return None


def checkpoint_advice(folder: str | os.PathLike) -> str:
    """What a rerun after a full disk continues from: the checkpoint that exists, or none."""
    from pathlib import Path

    found = sorted((Path(folder) / "checkpoints").glob("rank*.pt"))
    if found:
        return f"; the checkpoint {found[0]} remains, and the same command resumes from it"
    return "; no checkpoint was saved, so the same command starts again from the first image"


#: The exit status :func:`cli` ends the process with (``None``: the interpreter's own exit).
_EXIT_STATUS: dict[str, int | None] = {"code": None}


def cli() -> None:
    """The command line's entry (the ``torchstereo`` script, ``python -m torchstereo``):
    :func:`main`, after which the process ends without the interpreter's teardown
    (:func:`_end_without_teardown`). Called in a Python process of one's own, :func:`main`
    exits as any function does."""
    atexit.register(_end_without_teardown)  # the last handler to run (they run in reverse)
    try:
        main()
    except SystemExit as stop:
        if stop.code is None or isinstance(stop.code, int):
            _EXIT_STATUS["code"] = stop.code or 0
        raise
    _EXIT_STATUS["code"] = 0


def _end_without_teardown() -> None:
    """The last exit handler: after Python has joined its threads and run every other handler,
    close the logs, flush the standard streams and end the process with the command's status,
    skipping the teardown of the interpreter's modules and objects. That teardown writes
    nothing (every file of a run is closed and synced before :func:`main` returns) and took
    0.5–1 s after a run that loaded torch and scipy (docs/RESULTS.md, "One core under both
    front doors"). An exit with a message or a traceback keeps the interpreter's own exit."""
    code = _EXIT_STATUS["code"]
    if code is None:
        return
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # (a reader that left: nothing more to flush)
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    cli()

"""The command line's faults (the hostile-inputs cases of ``python -m torchstereo``): each case
gives the right number or one clear line with its exit code, never a traceback, and touches
no file of a run it is locked out of. Full disks and file-size limits are simulated in this
process by making the write functions raise the system's error."""

from __future__ import annotations

import builtins
import errno
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchstereo import __main__ as cli
from torchstereo import compose, run
from torchstereo.config import ConfigError, check_added_keys
from torchstereo.engine import checks, lock
from torchstereo.engine.lock import LOCK_NAME, RunFolderBusyError, RunFolderLock
from torchstereo.engine.schedule import Schedule, evaluation_steps
from torchstereo.io import _atomic

TINY = ["experiment=stereo_v_white", "size=8", "n_images=100", "batch_size=50",
        "progress=false", "tensorboard=false", "log_every=0"]  # fmt: skip
ROOT = Path(__file__).resolve().parent.parent


def _cli(capsys, *args: str) -> tuple[int, str]:
    """Run the command line in this process: (exit code, stderr)."""
    argv = sys.argv
    sys.argv = ["torchstereo", *args]
    try:
        cli.main()
        code = 0
    except SystemExit as stop:
        code = stop.code
    finally:
        sys.argv = argv
    return code, capsys.readouterr().err


def _one_line(err: str, start: str = "torchstereo: ") -> str:
    """The last line of stderr, which must be the error's only line (no traceback)."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith(start)]
    assert len(lines) == 1, err
    return lines[0]


# ----------------------------------------------------------------------- 10: lock gaps
def test_a_locked_out_run_leaves_the_running_folders_hydra_files_alone(tmp_path, capsys):
    folder = tmp_path / "run"
    (folder / ".hydra").mkdir(parents=True)
    overrides = folder / ".hydra" / "overrides.yaml"
    overrides.write_text("- render.beta=30\n")
    with RunFolderLock(folder):  # the running first run
        code, err = _cli(capsys, *TINY, "render.beta=10", f"hydra.run.dir={folder}")
    assert code == 1 and "in use by another torchstereo run" in _one_line(err)
    assert overrides.read_text() == "- render.beta=30\n"
    assert sorted(p.name for p in (folder / ".hydra").iterdir()) == ["overrides.yaml"]
    assert not (folder / "torchstereo.log").exists()


def test_a_locked_out_sweep_writes_nothing_in_a_job_folder_the_first_sweep_runs(tmp_path):
    from torchstereo.config import run_folder_name

    job = tmp_path / run_folder_name([*TINY, "render.beta=0", "seed=1"])  # a later job
    (job / ".hydra").mkdir(parents=True)
    overrides = job / ".hydra" / "overrides.yaml"
    overrides.write_text("- seed=1\n")
    with RunFolderLock(job):  # the first sweep is running this job
        sweep = subprocess.run([sys.executable, "-m", "torchstereo", "-m", *TINY, "seed=0,1",
                                f"hydra.sweep.dir={tmp_path}"], capture_output=True, text=True,
                               timeout=120, cwd=ROOT)  # fmt: skip
    assert sweep.returncode == 1, sweep.stderr
    assert "in use by another torchstereo run" in _one_line(sweep.stderr)
    assert overrides.read_text() == "- seed=1\n"
    assert sorted(p.name for p in (job / ".hydra").iterdir()) == ["overrides.yaml"]
    assert not list(tmp_path.rglob("*.log")) and not list(tmp_path.rglob("results.h5"))
    assert not (tmp_path / "multirun.yaml").exists()


def test_a_sweep_with_its_own_subfolder_names_locks_the_folders_its_jobs_run_in(tmp_path):
    sweep = subprocess.run([sys.executable, "-m", "torchstereo", "-m", *TINY, "render.beta=0",
                            "seed=0,1", f"hydra.sweep.dir={tmp_path}",
                            "hydra.sweep.subdir=${hydra.job.num}"], capture_output=True,
                           text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert sweep.returncode == 0, sweep.stderr
    assert sorted(p.parent.name for p in tmp_path.glob("*/.torchstereo.lock")) == ["0", "1"]
    assert sorted(p.parent.name for p in tmp_path.glob("*/results.h5")) == ["0", "1"]


@pytest.mark.parametrize(
    "folder", ["/tmp/a'b$c", "/tmp/x=1,2 y", "/tmp/${x}", r"C:\tmp\d", "/tmp/a\\'b", "/tmp/e\\"]
)
def test_a_sweep_folder_passes_to_every_job_as_it_was_named(folder):
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from torchstereo.engine.sweep import quoted_value

    parsed = OverridesParser.create().parse_overrides([f"hydra.sweep.dir={quoted_value(folder)}"])
    assert OmegaConf.create({"dir": parsed[0].value()}).dir == folder


@pytest.mark.parametrize("name", ["RANK", "SLURM_PROCID"])
def test_a_rank_left_in_the_environment_does_not_skip_the_lock(tmp_path, monkeypatch, name):
    monkeypatch.setenv(name, "3")
    folder = tmp_path / "run"
    with RunFolderLock(folder), pytest.raises(RunFolderBusyError, match="in use"):
        run(compose(TINY), output_dir=folder)
    assert not (folder / "results.h5").exists()


def test_a_launchers_worker_rank_is_recognised_by_its_whole_environment(monkeypatch):
    names = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "NODE_RANK", "MASTER_ADDR", "MASTER_PORT",
             "TORCHELASTIC_RUN_ID", "SLURM_PROCID", "SLURM_NTASKS", "SLURM_STEP_ID")  # fmt: skip
    for name in names:
        monkeypatch.delenv(name, raising=False)
    assert lock.worker_rank() is None and lock.launches_ranks()
    torchrun = {"TORCHELASTIC_RUN_ID": "x", "RANK": "2", "WORLD_SIZE": "4"}
    srun = {"SLURM_PROCID": "1", "SLURM_NTASKS": "2", "SLURM_STEP_ID": "0"}
    fabric = {"LOCAL_RANK": "1", "NODE_RANK": "0", "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1",
              "MASTER_PORT": "29500"}  # fmt: skip
    for env, rank in ((torchrun, 2), (srun, 1), (fabric, 1)):
        with monkeypatch.context() as patch:
            for key, value in env.items():
                patch.setenv(key, value)
            assert lock.worker_rank() == rank and not lock.launches_ranks()
            patch.setenv("WORLD_SIZE" if "WORLD_SIZE" in env else "SLURM_NTASKS", "1")
            assert lock.launches_ranks()  # one process: it locks its folder itself


# --------------------------------------------------------- 12: sizes refused from numbers
def _reference_steps(schedule: Schedule, report_at, log_every) -> dict[int, str]:
    """The evaluation steps by walking every image count (the definition, not a formula)."""
    marks = {int(n): "report" for n in report_at}
    if log_every:
        for n in range(log_every, schedule.n_images, log_every):
            marks.setdefault(n, "log")
    steps: dict[int, str] = {}
    for step in range(schedule.n_steps - 1):
        before = schedule.images_after(step - 1) if step else 0
        kinds = {kind for n, kind in marks.items() if before < n <= schedule.images_after(step)}
        if kinds:
            steps[step] = "report" if "report" in kinds else "log"
    return steps


@pytest.mark.parametrize(
    "n, batch, world, report_at, log_every",
    [(1000, 50, 1, (), 100), (1000, 30, 3, (7, 500, 999), 70), (997, 7, 2, (2, 13), 1),
     (120, 500, 1, (), 10), (5000, 100, 4, (4000,), 450)],
)  # fmt: skip
def test_evaluation_steps_match_their_definition(n, batch, world, report_at, log_every):
    schedule = Schedule(n, batch, world)
    expected = _reference_steps(schedule, report_at, log_every)
    assert evaluation_steps(schedule, report_at=report_at, log_every=log_every) == expected


def test_evaluation_steps_do_not_walk_the_steps_of_a_huge_run(monkeypatch):
    calls = []
    original = Schedule.images_after

    def counted(self, step):
        calls.append(step)
        if len(calls) > 10_000:
            raise AssertionError("evaluation_steps walks the steps")
        return original(self, step)

    monkeypatch.setattr(Schedule, "images_after", counted)
    schedule = Schedule(10**12, 500, 1)
    steps = evaluation_steps(schedule, report_at=[10**11], log_every=10**9)
    assert len(steps) == 999 and steps[10**11 // 500 - 1] == "report"


def test_an_absurd_n_images_is_refused_before_anything_is_allocated():
    started = time.perf_counter()
    with pytest.raises(ConfigError, match=r"log_every=10000 asks for 100,000,000 running"):
        checks.check_counts(compose(["n_images=1000000000000"]))
    assert time.perf_counter() - started < 10
    with pytest.raises(ConfigError, match=r"below 2\*\*63"):
        checks.check_counts(compose([f"n_images={2**63}", "log_every=0"]))


def test_a_huge_size_is_refused_from_its_numbers_before_any_stage_is_built(monkeypatch):
    from torchstereo.engine.grid import build_points
    from torchstereo.observer import Observer

    def built(*args, **kwargs):
        raise AssertionError("a stage was built for a size its numbers refuse")

    monkeypatch.setattr(Observer, "from_config", built)
    with pytest.raises(ConfigError, match=r"size=700, batch_size=500: the run needs at least"):
        build_points(compose(["size=700"]))


# ------------------------------------------------------ 14: one line for refused writes
def _refuse_writes(monkeypatch, code: int, when=lambda data: True) -> None:
    def refused(fd, data):
        if when(data):
            raise OSError(code, os.strerror(code))
        os.write(fd, data)

    monkeypatch.setattr(_atomic, "_write_all", refused)


def test_a_file_size_limit_is_one_line_naming_the_file(tmp_path, monkeypatch, capsys):
    _refuse_writes(monkeypatch, errno.EFBIG, lambda data: bytes(data[:4]) == b"\x89HDF")
    code, err = _cli(capsys, *TINY, f"hydra.run.dir={tmp_path}")
    line = _one_line(err)
    assert code == 1 and str(tmp_path / "results.h5") in line and "ulimit -f" in line


@pytest.mark.parametrize("where", ["folder", "lock"])
def test_a_full_disk_at_the_start_is_one_line(tmp_path, monkeypatch, capsys, where):
    folder = tmp_path / "run"
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if where == "folder":
        mkdir = Path.mkdir

        def no_room(self, *args, **kwargs):
            if self == folder:
                raise full
            return mkdir(self, *args, **kwargs)

        monkeypatch.setattr(Path, "mkdir", no_room)
    else:
        real_open = os.open

        def no_room(path, *args, **kwargs):
            if str(path).endswith(LOCK_NAME):
                raise full
            return real_open(path, *args, **kwargs)

        monkeypatch.setattr(lock.os, "open", no_room)
    code, err = _cli(capsys, *TINY, f"hydra.run.dir={folder}")
    line = _one_line(err)
    assert code == 1 and "the disk is full" in line and str(folder) in line


def _read_only(monkeypatch, folder: Path) -> None:
    """Every write into ``folder`` fails as in a read-only folder (tests may run as root)."""
    real_os_open, real_open = os.open, builtins.open
    denied = PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    writes = os.O_WRONLY | os.O_RDWR | os.O_CREAT

    def inside(path) -> bool:
        return str(Path(os.path.abspath(path))).startswith(str(folder))

    def os_open(path, flags, *args, **kwargs):
        if flags & writes and inside(path):
            raise denied
        return real_os_open(path, flags, *args, **kwargs)

    def open_(file, mode="r", *args, **kwargs):
        if isinstance(file, str | os.PathLike) and set(mode) & set("wax+") and inside(file):
            raise denied
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(os, "open", os_open)
    monkeypatch.setattr(builtins, "open", open_)


def test_a_finished_run_is_read_back_from_a_read_only_folder(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "run"
    first = run(compose(TINY), output_dir=folder)
    before = sorted(p.name for p in folder.iterdir())
    (folder / LOCK_NAME).unlink()  # a folder someone else ran in and handed over
    with monkeypatch.context() as patch:
        _read_only(patch, folder)
        assert run(compose(TINY), output_dir=folder)["snr"] == first["snr"]
        code, err = _cli(capsys, *TINY, f"hydra.run.dir={folder}")
    assert code == 0, err
    assert sorted(p.name for p in folder.iterdir()) == [n for n in before if n != LOCK_NAME]


def test_a_read_only_folder_without_a_finished_run_is_one_line(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "run"
    folder.mkdir()
    _read_only(monkeypatch, folder)
    with pytest.raises(PermissionError, match="cannot write the run folder"):
        run(compose(TINY), output_dir=folder)
    code, err = _cli(capsys, *TINY, f"hydra.run.dir={folder}")
    assert code == 1 and "cannot write the run folder" in _one_line(err)


_VOLUMES_FULL = """
import errno, io, sys
from torchstereo.volumes import from_file
from torchstereo.volumes.__main__ import main

class Full(io.FileIO):  # the disk fills up after 64 KiB
    def write(self, data):
        if self.tell() + memoryview(data).nbytes > 2**16:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)

from_file.open = lambda path, mode: Full(path, mode.replace("b", ""))
sys.exit(main([sys.argv[1], "--background", "white", "--n", "200", "size=16"]))
"""


def test_a_full_disk_in_the_volumes_command_is_one_line(tmp_path):
    target = tmp_path / "volumes.h5"
    done = subprocess.run([sys.executable, "-c", _VOLUMES_FULL, str(target)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)  # fmt: skip
    line = _one_line(done.stderr, "torchstereo.volumes: ")
    assert done.returncode == 1 and str(target) in line and "the disk is full" in line
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------- 15: what a full disk leaves, and says
def test_a_full_disk_at_the_results_says_which_checkpoint_exists(tmp_path, monkeypatch, capsys):
    full_from_now_on = []

    def when(data):  # the disk fills at the results write and stays full
        full_from_now_on.append(bytes(data[:4]) == b"\x89HDF" or any(full_from_now_on))
        return full_from_now_on[-1]

    _refuse_writes(monkeypatch, errno.ENOSPC, when)
    code, err = _cli(capsys, *TINY, "checkpoint_every=10", f"hydra.run.dir={tmp_path}")
    line = _one_line(err)
    assert code == 1 and str(tmp_path / "results.h5") in line and "rank0.pt" not in line
    assert "no checkpoint was saved" in line and "resumes" not in line
    assert not (tmp_path / "checkpoints" / "rank0.pt").exists()


def test_a_killed_writes_leftovers_go_when_the_folder_is_next_locked(tmp_path):
    folder = tmp_path / "run"
    run(compose(TINY), output_dir=folder)
    past = time.time() - 3600
    stale = [folder / ".results.h5.k1lled00.tmp", folder / "checkpoints" / ".rank0.pt.k1lled00.tmp"]
    kept = folder / ".notes.txt.k1lled00.tmp"  # not a file the run writes
    for path in (*stale, kept):
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(b"half a file")
        os.utime(path, (past, past))
    run(compose(TINY), output_dir=folder)  # read back: results.h5 is not written again
    assert not any(path.exists() for path in stale) and kept.exists()


# ---------------------------------------------------------------------------- 17: typos
def test_a_misspelt_key_names_the_nearest_one(capsys):
    code, err = _cli(capsys, "render.bta=10")
    line = _one_line(err)
    assert code == 2 and line.endswith("did you mean render.beta?")
    code, err = _cli(capsys, "experiment=user_images", "images.layot=views")
    assert code == 2 and _one_line(err).endswith("did you mean images.layout?")
    code, err = _cli(capsys, "background=lumpyy")
    assert code == 2 and "did you mean background=lumpy?" in _one_line(err)


def test_an_added_key_nothing_reads_is_refused_with_the_nearest_one(tmp_path, capsys):
    code, err = _cli(capsys, *TINY, "+n_image=10", f"hydra.run.dir={tmp_path}")
    line = _one_line(err)
    assert code == 2 and "n_image" in line and line.endswith("did you mean n_images?")
    assert not (tmp_path / "results.h5").exists()


@pytest.mark.parametrize(
    "overrides",
    [["+sweep.beta=[0,10]", "+sweep.amplitude=[0.05]"], ["+class_streams=[4,5]"],
     ["channels=mscho_c", "+channels.n_depth_channels=2"]],
)  # fmt: skip
def test_the_added_keys_the_code_reads_still_work(overrides):
    check_added_keys(compose(overrides), overrides)
    with pytest.raises(ConfigError, match="did you mean render.beta"):
        check_added_keys(compose(["+render.betta=3"]), ["+render.betta=3"])


# ------------------------------------------------------------------------ start-up
def _imports(*args: str) -> tuple[int, set[str]]:
    done = subprocess.run([sys.executable, "-X", "importtime", "-m", "torchstereo", *args],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    names = {line.rsplit("|", 1)[1].strip() for line in done.stderr.splitlines() if "|" in line}
    return done.returncode, names


@pytest.mark.parametrize(
    "args",
    [
        ("--help",),
        ("render.bta=10",),
        ("+n_image=3",),
        ("roi=nan",),
        ("n_images=x",),
        ("experiment=stereo_v_white", "render.beta=400"),
    ],
)
def test_help_and_a_refused_configuration_do_not_load_torch(args):
    code, names = _imports(*args)
    assert code in (0, 2) and "hydra" in names
    assert "torch" not in names and "scipy" not in names and "h5py" not in names


def test_the_observer_is_importable_from_the_package():
    done = subprocess.run(
        [sys.executable, "-c", "import sys, torchstereo; assert 'torch' not in sys.modules; "
         "from torchstereo import Observer; print(Observer.__module__)"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "torchstereo.observer"


# ------------------------------------------------- 18: mistakes with the user's images
def _stacks(tmp_path: Path, shape: tuple[int, ...]) -> tuple[Path, Path]:
    import numpy as np

    rng = np.random.default_rng(5)
    paths = []
    for cls, shift in (("absent", 0.0), ("present", 0.5)):
        path = tmp_path / f"{cls}.npy"
        np.save(path, (rng.standard_normal(shape) + shift).astype(np.float32))
        paths.append(path)
    return paths[0], paths[1]


@pytest.mark.parametrize(
    "setting, message",
    [("images.layout=view", "images.layout must be one of images, views, volumes"),
     ("images.layout=views", "images.layout=views reads a 4-D stack (N, V, H, W): N sets of V "
      "views, but {absent} holds a 3-D stack (40, 4, 4): 40 images of 4 × 4"),
     ("images.present=", "images.present is not set")],
)  # fmt: skip
def test_user_image_mistakes_are_one_line_in_the_command_lines_syntax(
    tmp_path, capsys, setting, message
):
    absent, present = _stacks(tmp_path, (40, 4, 4))
    args = ["experiment=user_images", f"images.absent={absent}", f"images.present={present}",
            "progress=false", "tensorboard=false", f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    if setting == "images.present=":
        args.remove(f"images.present={present}")
    else:
        args.append(setting)
    code, err = _cli(capsys, *args)
    line = _one_line(err)
    assert code == 2 and message.format(absent=absent) in line
    assert (
        "background." not in line and "cannot be read" not in line and "holds 1 image" not in line
    )


def test_the_same_check_speaks_pythons_syntax_to_observe(tmp_path):
    absent, present = _stacks(tmp_path, (40, 4, 4))
    settings = {"absent": str(absent), "present": str(present), "layout": "views"}
    with pytest.raises(ConfigError, match=r'^layout="views" reads a 4-D stack .* leave layout '):
        checks.check_given_images(settings, checks.python_spelling)
    with pytest.raises(ConfigError, match=r"^present is not set: .* \(present=\"PATH\"\)"):
        checks.check_given_images({"absent": str(absent)}, checks.python_spelling)


@pytest.mark.parametrize(
    "keywords, message",
    [({"layout": "view"}, "layout must be one of images, views, volumes (or None: "),
     ({"layout": "views"}, 'layout="views" reads a 4-D stack (N, V, H, W): N sets of V views, '
      "but {absent} holds a 3-D stack (40, 4, 4): 40 images of 4 × 4; leave layout unset (None)"),
     ({"present": None}, 'present is not set: give the signal-present images as an array, file, '
      'folder or pattern (present="PATH")')],
)  # fmt: skip
def test_observe_gets_the_command_lines_user_image_checks_in_pythons_syntax(
    tmp_path, keywords, message
):
    from torchstereo import observe

    absent, present = _stacks(tmp_path, (40, 4, 4))
    given = {"absent": str(absent), "present": str(present), **keywords}
    with pytest.raises(ConfigError) as caught:
        observe(given.pop("absent"), given.pop("present"), **given)
    line = str(caught.value)
    assert line.startswith(message.format(absent=absent)), line
    assert "\n" not in line and "images." not in line and "cannot be read" not in line
    assert "holds 1 image" not in line


# ------------------------------------------------------------ 19: help and feedback
def test_help_for_an_experiment_lists_the_keys_it_reads():
    done = subprocess.run([sys.executable, "-m", "torchstereo", "--help", "experiment=user_images"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr
    keys = done.stdout.split("== Most used keys", 1)[1]
    for key in ("images.absent=???", "images.present=???", "images.layout=null", "n_images=null"):
        assert f"\n  {key}  " in keys, key
    assert "render.beta" not in keys and "signal.amplitude" not in keys


def test_the_configuration_reference_has_an_images_table():
    from torchstereo import docs

    text = docs.config_markdown()
    for key in ("absent", "present", "layout", "dataset", "split", "test_fraction", "signal"):
        assert f"\n| `images.{key}` |" in text, key


def test_a_run_says_what_it_is_about_to_run_and_where_the_results_went(tmp_path, capsys):
    code, err = _cli(capsys, *TINY, f"hydra.run.dir={tmp_path}")
    log = (tmp_path / "torchstereo.log").read_text()
    assert code == 0, err
    about = re.search(
        rf"Stereo_V: 100 images per class, p = 128, unknown_means estimator, on (cpu|cuda); "
        rf"run folder {re.escape(str(tmp_path))}\n",
        log,
    )
    assert about is not None and about.start() < log.index("images streamed")
    assert (
        _one_line(err, "torchstereo: results in")
        == f"torchstereo: results in {tmp_path / 'results.h5'}"
    )
    code, err = _cli(capsys, *TINY, f"hydra.run.dir={tmp_path}")  # read back: nothing new
    assert code == 0 and "results in" not in err


def test_too_few_given_images_speak_of_the_images_not_of_n_images(tmp_path, capsys):
    absent, present = _stacks(tmp_path, (20, 8, 8))
    code, err = _cli(capsys, "experiment=user_images", f"images.absent={absent}",
                     f"images.present={present}", f"hydra.run.dir={tmp_path / 'run'}")  # fmt: skip
    line = _one_line(err)
    assert code == 2 and "the given images hold 10 per class for training" in line
    assert "n_images" not in line and "channels=laguerre_gauss" in line


def test_too_many_values_per_given_image_suggest_channels_not_the_analytic_path(tmp_path, capsys):
    absent, present = _stacks(tmp_path, (4, 128, 128))  # p = 16384
    code, err = _cli(capsys, "experiment=user_images", f"images.absent={absent}",
                     f"images.present={present}", f"hydra.run.dir={tmp_path / 'run'}")  # fmt: skip
    line = _one_line(err)
    assert code == 2 and "p = 16384" in line and "channels=laguerre_gauss" in line
    assert "estimator=theoretical" not in line


def test_an_added_key_nothing_reads_is_refused_in_python_and_in_every_sweep_job(tmp_path):
    with pytest.raises(ConfigError, match=r"\+n_image: no part of torchstereo reads n_image"):
        compose(["+n_image=10"])
    sweep = subprocess.run([sys.executable, "-m", "torchstereo", "-m", *TINY, "seed=0,1",
                            "+n_imags=5", f"hydra.sweep.dir={tmp_path}"], capture_output=True,
                           text=True, timeout=120, cwd=ROOT)  # fmt: skip
    line = _one_line(sweep.stderr)
    assert sweep.returncode == 2 and "sweep job #0" in line and "did you mean n_images?" in line
    assert not list(tmp_path.rglob("results.h5"))


def test_no_config_sets_hydras_mode():
    """The command line skips Hydra's composition that only reads hydra.mode (__main__)."""
    from omegaconf import OmegaConf

    for path in (ROOT / "conf").rglob("*.yaml"):
        node = OmegaConf.load(path)
        assert OmegaConf.select(node, "hydra.mode", default=None) is None, path

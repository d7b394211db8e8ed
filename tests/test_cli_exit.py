"""The command line ends its process without the interpreter's teardown, and loses nothing.

``python -m torchstereo`` and the ``torchstereo`` script run :func:`torchstereo.__main__.cli`:
after the run, Python joins its threads and runs the other exit handlers, then the last one
closes the logs, flushes the standard streams and calls ``os._exit`` with the command's status.
These tests run the real command in a fresh process and read back what it wrote.
"""

from __future__ import annotations

import subprocess
import sys

import h5py

TINY = ["experiment=stereo_v_white", "size=8", "n_images=100", "batch_size=50", "log_every=0"]


def _command(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "torchstereo", *args], capture_output=True, text=True, timeout=300
    )


def test_a_run_ends_with_status_zero_and_every_output_complete(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    done = _command(*TINY, "progress=false", f"hydra.run.dir={tmp_path}")
    assert done.returncode == 0, done.stderr
    assert done.stderr.rstrip().endswith(f"results in {tmp_path / 'results.h5'}")
    with h5py.File(tmp_path / "results.h5", "r") as handle:
        assert bool(handle.attrs["complete"])
    log = (tmp_path / "torchstereo.log").read_text()
    assert "estimated and written" in log.splitlines()[-1]  # the last record reached the file
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert events.Tags()["images"]  # the sample views, Δ and K′ logged at the end
    again = _command(*TINY, "progress=false", f"hydra.run.dir={tmp_path}")
    assert again.returncode == 0, again.stderr  # the folder's lock went with the process
    assert "already holds this finished run" in again.stdout + again.stderr


def test_a_refused_configuration_and_the_help_keep_their_status_and_their_lines(tmp_path):
    refused = _command(*TINY, "render.beta=400", f"hydra.run.dir={tmp_path}")
    assert refused.returncode == 2
    assert refused.stderr.count("\n") == 1 and "render.beta" in refused.stderr
    helped = _command("--help")  # a long text on a pipe: flushed to its last line
    assert helped.returncode == 0 and not helped.stderr
    assert helped.stdout.rstrip().endswith(
        'torchstereo.run(torchstereo.compose(["experiment=NAME", ...]))'
    )


def test_without_a_recorded_status_the_handler_leaves_the_exit_to_the_interpreter():
    """Imported (or main() called) in a process of one's own, nothing ends the process early:
    the handler does nothing without the status that cli() records."""
    script = (
        "import torchstereo.__main__ as m\n"
        "m._end_without_teardown()\n"  # no status recorded: returns
        "print('still here')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout == "still here\n"

"""End-to-end runs of every observer at 16³ with few images: files, processes, resume, logs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from torchstereo.config import ConfigError, compose
from torchstereo.engine.grid import build_points
from torchstereo.engine.schedule import Schedule
from torchstereo.io.results import read_results
from torchstereo.runner import run

SMALL = ["size=16", "progress=false", "batch_size=100", "log_every=0"]


def tiny(*overrides: str):
    return compose([*SMALL, *overrides])


OBSERVER_RUNS = {
    "stereo_v": ["observer=stereo_v", "render.beta=10", "n_images=400"],
    "ideal2d_e": ["observer=ideal2d_e", "n_images=400"],
    "ideal2d_t": ["observer=ideal2d_t"],
    "stereo_2d": ["observer=stereo_2d", "n_images=400"],
    "ideal3d": ["observer=ideal3d", "roi=4", "n_images=200"],
}


@pytest.mark.parametrize("name", sorted(OBSERVER_RUNS))
def test_each_observer_writes_a_valid_results_file(name, tmp_path):
    cfg = tiny(*OBSERVER_RUNS[name], "tensorboard=false")
    result = run(cfg, output_dir=tmp_path)
    data = read_results(result.path)
    assert data["attrs"]["observer"] == cfg.observer.name
    assert data["attrs"]["seed"] == 0
    assert "n_images" in data["attrs"]["config"]
    snr = data["snr"]
    for key in (
        "snr",
        "snr_biased",
        "snr2_unbiased",
        "ci_low",
        "ci_high",
        "level",
        "auc_from_snr",
        "auc_from_snr_ci_low",
        "auc_from_snr_ci_high",
        "gamma",
        "rank",
        "p",
        "n_absent",
        "n_present",
        "estimator",
    ):
        assert key in snr, key
    assert snr["ci_low"] <= snr["snr"] <= snr["ci_high"]
    assert snr["p"] == data["signal"].shape[0] == data["template"].shape[0]
    assert data["kprime"].ndim == 2
    if cfg.estimator.name != "theoretical":
        assert data["mean_absent"].shape == (snr["p"],)
        assert data["samples/absent"].shape[0] == cfg.samples_to_save
        assert data["covariance"].shape == (snr["p"], snr["p"])
        assert data["timing"]["images_per_s"] > 0
    if cfg.estimator.name == "unknown_means":
        assert data["samples/present"].shape[1] == 2
        assert "mean_present" in data


def test_finished_run_is_not_recomputed(tmp_path):
    cfg = tiny(*OBSERVER_RUNS["ideal2d_e"], "tensorboard=false")
    first = run(cfg, output_dir=tmp_path)
    stamp = first.path.stat().st_mtime_ns
    again = run(cfg, output_dir=tmp_path)
    assert again.path.stat().st_mtime_ns == stamp and again["snr"] == first["snr"]
    forced = run(
        tiny(*OBSERVER_RUNS["ideal2d_e"], "tensorboard=false", "force=true"), output_dir=tmp_path
    )
    assert forced.path.stat().st_mtime_ns != stamp
    assert forced["snr"] == pytest.approx(first["snr"], rel=1e-12)


def test_results_do_not_depend_on_batch_size(tmp_path):
    a = run(
        tiny(*OBSERVER_RUNS["stereo_v"], "tensorboard=false", "batch_size=400"),
        output_dir=tmp_path / "a",
    )
    b = run(
        tiny(*OBSERVER_RUNS["stereo_v"], "tensorboard=false", "batch_size=37"),
        output_dir=tmp_path / "b",
    )
    assert b["snr"] == pytest.approx(a["snr"], rel=1e-9)
    assert b["ci_high"] == pytest.approx(a["ci_high"], rel=1e-9)


def test_one_and_two_fabric_processes_agree(tmp_path):
    base = [*OBSERVER_RUNS["stereo_v"], "tensorboard=false", "batch_size=50"]
    one = run(tiny(*base), output_dir=tmp_path / "one")
    two = run(tiny(*base, "fabric=cpu_processes"), output_dir=tmp_path / "two")
    assert two["snr"] == pytest.approx(one["snr"], rel=1e-9)
    assert two["ci_low"] == pytest.approx(one["ci_low"], rel=1e-9)
    assert two["rank"] == one["rank"]


def test_interrupt_and_resume_equals_uninterrupted(tmp_path, monkeypatch):
    overrides = [
        *OBSERVER_RUNS["stereo_v"],
        "tensorboard=false",
        "batch_size=40",
        "checkpoint_every=3",
    ]
    reference = run(tiny(*overrides), output_dir=tmp_path / "reference")

    original = Schedule.indices

    def interrupting(self, step, rank):
        if step == 5:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C in the middle of a step
        return original(self, step, rank)

    monkeypatch.setattr(Schedule, "indices", interrupting)
    with pytest.raises(KeyboardInterrupt):
        run(tiny(*overrides), output_dir=tmp_path / "resumed")
    assert not (tmp_path / "resumed" / "results.h5").exists()
    assert (tmp_path / "resumed" / "checkpoints" / "rank0.pt").exists()
    monkeypatch.setattr(Schedule, "indices", original)

    steps_seen = []

    def counting(self, step, rank):
        steps_seen.append(step)
        return original(self, step, rank)

    monkeypatch.setattr(Schedule, "indices", counting)
    resumed = run(tiny(*overrides), output_dir=tmp_path / "resumed")
    assert min(steps_seen) == 6  # continued after the interrupted step, not from zero
    assert resumed["snr"] == reference["snr"]  # bit-identical moments
    assert resumed["ci_low"] == reference["ci_low"]


def _cli(*args: str, cwd: Path, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "torchstereo", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


@pytest.mark.slow
def test_kill_and_resume_from_the_command_line(tmp_path):
    args = [
        *SMALL,
        "observer=stereo_v",
        "render.beta=10",
        "n_images=6000",
        "batch_size=20",
        "checkpoint_every=5",
        "tensorboard=false",
    ]
    run_dir = tmp_path / "killed"
    proc = _cli(*args, f"hydra.run.dir={run_dir}", cwd=tmp_path)
    checkpoint = run_dir / "checkpoints" / "rank0.pt"
    import time

    deadline = time.monotonic() + 120
    while not checkpoint.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run_dir / "results.h5").exists(), "run finished before it could be killed"
    resumed = _cli(*args, f"hydra.run.dir={run_dir}", cwd=tmp_path)
    output, _ = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, output
    assert "resuming" in output
    reference = run(tiny(*args[len(SMALL) :]), output_dir=tmp_path / "reference")
    assert read_results(run_dir / "results.h5")["snr"]["snr"] == pytest.approx(
        reference["snr"], rel=1e-12
    )


def test_stereo_2d_at_beta_zero_reproduces_ideal2d_t(tmp_path):
    # A 99.9% exact interval (about ±3.3 standard errors): a seeded check that can fail only
    # when Stereo_2D is off by more than sampling explains.
    theory = run(tiny("observer=ideal2d_t", "tensorboard=false"), output_dir=tmp_path / "t")
    stereo = run(
        tiny("observer=stereo_2d", "n_images=3000", "tensorboard=false", "estimator.level=0.999"),
        output_dir=tmp_path / "s",
    )
    assert stereo["rank"] == 256 and stereo["p"] == 512  # left = right: half the rank
    assert stereo["ci_low"] <= theory["snr"] <= stereo["ci_high"]
    assert stereo["ci_high"] - stereo["ci_low"] < 0.1 * theory["snr"]


def test_ideal2d_e_converges_to_ideal2d_t(tmp_path):
    theory = run(tiny("observer=ideal2d_t", "tensorboard=false"), output_dir=tmp_path / "t")
    counts = [400, 1600, 6400]
    result = run(
        tiny(
            "observer=ideal2d_e",
            "n_images=6400",
            "batch_size=200",
            "tensorboard=false",
            f"report_at=[{','.join(map(str, counts))}]",
        ),
        output_dir=tmp_path / "e",
    )
    with h5py.File(result.path) as handle:
        conv = {key: handle["convergence"][key][()] for key in handle["convergence"]}
    assert list(conv["n_images"]) == counts
    widths = conv["ci_high"] - conv["ci_low"]
    assert all(widths[1:] < widths[:-1])
    standard_errors = widths / (2 * 1.96)
    assert all(abs(conv["snr"] - theory["snr"]) <= 4 * standard_errors)
    assert conv["snr"][-1] == pytest.approx(result["snr"])


def test_tensorboard_events_hold_snr_and_images(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run(
        tiny("observer=stereo_v", "render.beta=10", "n_images=1200", "log_every=400"),
        output_dir=tmp_path,
    )
    events = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    tags = events.Tags()
    assert {"snr/snr", "snr/ci_low", "snr/ci_high", "throughput/images_per_s"} <= set(
        tags["scalars"]
    )
    assert {
        "samples/absent/left",
        "samples/absent/right",
        "samples/present/left",
        "signal/delta",
        "covariance/kprime",
    } <= set(tags["images"])
    snr_points = events.Scalars("snr/snr")
    assert [p.step for p in snr_points] == [400, 800, 1200]


def test_multirun_over_two_betas_writes_two_results(tmp_path):
    proc = _cli(
        "-m",
        *SMALL,
        "observer=stereo_v",
        "n_images=300",
        "tensorboard=false",
        "render.beta=0,10",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        cwd=tmp_path,
    )
    output, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, output
    files = sorted((tmp_path / "sweep").rglob("results.h5"))
    assert len(files) == 2
    betas = sorted(
        float(read_results(f, datasets=False)["attrs"]["config"].split("beta: ")[1].split()[0])
        for f in files
    )
    assert betas == [0.0, 10.0]


def test_command_line_reports_config_errors_readably(tmp_path):
    proc = _cli("n_images=0", f"hydra.run.dir={tmp_path / 'bad'}", cwd=tmp_path)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert "configuration error" in output and "n_images" in output
    assert "Traceback" not in output


def test_sweep_points_equal_single_runs(tmp_path):
    base = ["observer=stereo_v", "n_images=300", "tensorboard=false"]
    sweep = run(
        tiny(*base, "+sweep.beta=[0,10]", "+sweep.amplitude=[0.05,0.09]"),
        output_dir=tmp_path / "sweep",
    )
    assert sorted(sweep.snr) == [
        "beta=0,amplitude=0.05", "beta=0,amplitude=0.09",
        "beta=10,amplitude=0.05", "beta=10,amplitude=0.09",
    ]  # fmt: skip
    for beta, amplitude in ((10, 0.09), (0, 0.05)):
        single = run(
            tiny(*base, f"render.beta={beta}", f"signal.amplitude={amplitude}"),
            output_dir=tmp_path / f"single-{beta}-{amplitude}",
        )
        point = sweep.snr[f"beta={beta},amplitude={amplitude}"]
        assert point["snr"] == pytest.approx(single["snr"], rel=1e-12)
        assert point["ci_low"] == pytest.approx(single["ci_low"], rel=1e-12)
    again = run(
        tiny(*base, "+sweep.beta=[0,10]", "+sweep.amplitude=[0.05,0.09]"),
        output_dir=tmp_path / "sweep",
    )
    # a finished sweep is read back, not recomputed
    assert {k: v["snr"] for k, v in again.snr.items()} == {
        k: v["snr"] for k, v in sweep.snr.items()
    }


def test_channelized_observers_through_the_pipeline(tmp_path):
    # White noise and a rotationally symmetric signal: 10 LG channels (width matched to the
    # signal) recover nearly all of the Hotelling SNR; a sampled channelized run agrees with
    # the channelized theory within its 99.9% interval; internal noise lowers the SNR.
    channels = ["channels=laguerre_gauss", "channels.width=6.0", "tensorboard=false"]
    hotelling = run(tiny("observer=ideal2d_t", "tensorboard=false"), output_dir=tmp_path / "h")
    theory = run(tiny("observer=ideal2d_t", *channels), output_dir=tmp_path / "t")
    assert theory["p"] == 10
    assert 0.99 * hotelling["snr"] <= theory["snr"] <= hotelling["snr"] * (1 + 1e-9)
    sampled = run(
        tiny("observer=ideal2d_e", "n_images=2000", "estimator.level=0.999", *channels),
        output_dir=tmp_path / "e",
    )
    assert sampled["p"] == sampled["rank"] == 10
    assert sampled["ci_low"] <= theory["snr"] <= sampled["ci_high"]
    noisy = run(
        tiny("observer=ideal2d_t", *channels, "channels.internal_noise_std=0.5"),
        output_dir=tmp_path / "n",
    )
    assert noisy["snr"] < 0.95 * theory["snr"]


def test_stereo_cho_and_displays_run(tmp_path):
    cho = run(
        tiny("experiment=stereo_cho", "n_images=300", "tensorboard=false"),
        output_dir=tmp_path / "cho",
    )
    assert cho["p"] == 20 and cho["ci_low"] <= cho["snr"] <= cho["ci_high"]
    base = ["observer=stereo_v", "render.beta=10", "n_images=400", "tensorboard=false"]
    clean = run(tiny(*base), output_dir=tmp_path / "clean")
    leaky = run(tiny(*base, "display=crosstalk", "display.left_to_right=0.3"),
                output_dir=tmp_path / "leaky")  # fmt: skip
    coarse = run(tiny(*base, "display=quantize", "display.bits=3"), output_dir=tmp_path / "q")
    assert leaky["snr"] != clean["snr"] and coarse["snr"] != clean["snr"]
    lcd = run(tiny(*base, "display=stereo_lcd"), output_dir=tmp_path / "lcd")
    assert lcd["p"] == 512


def test_user_volumes_as_the_background(tmp_path):
    import numpy as np

    rng = np.random.default_rng(0)
    np.save(tmp_path / "volumes.npy", rng.standard_normal((1200, 16, 16, 16), dtype=np.float32))
    result = run(
        tiny("observer=stereo_v", "render.beta=10", "background=file", "n_images=600",
             f"background.path={tmp_path / 'volumes.npy'}", "tensorboard=false"),
        output_dir=tmp_path / "run",
    )  # fmt: skip
    assert result["n_absent"] == result["n_present"] == 600 and result["p"] == 512
    with pytest.raises(ConfigError, match="holds 600 volumes per class"):
        run(
            tiny("observer=stereo_v", "render.beta=10", "background=file", "n_images=700",
                 f"background.path={tmp_path / 'volumes.npy'}", "tensorboard=false"),
            output_dir=tmp_path / "too-many",
        )  # fmt: skip


def test_paired_blocks_leave_the_totals_unchanged(tmp_path):
    base = ["observer=stereo_v", "render.beta=10", "n_images=1200", "batch_size=150",
            "tensorboard=false"]  # fmt: skip
    plain = run(tiny(*base), output_dir=tmp_path / "plain")
    blocked = run(tiny(*base, "paired_blocks=4"), output_dir=tmp_path / "blocked")
    assert blocked["snr"] == pytest.approx(plain["snr"], rel=1e-9)
    with h5py.File(blocked.path) as handle:
        assert list(handle["blocks/n_images"][()]) == [300, 300, 300, 300]
        block_snr = handle["blocks/snr"][()]
    assert np.all(np.isfinite(block_snr)) and len(block_snr) == 4
    with pytest.raises(ConfigError, match="paired blocks"):
        build_points(tiny(*base, "paired_blocks=8"))  # 150 images per block: too few


def test_command_line_runs_a_sweep(tmp_path):
    args = [*SMALL, "observer=stereo_v", "n_images=300", "tensorboard=false", "+sweep.beta=[0,10]"]
    proc = _cli(*args, f"hydra.run.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    output, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, output
    assert len(list((tmp_path / "sweep").glob("beta=*/results.h5"))) == 2


def test_results_record_where_and_how_they_were_made(tmp_path):
    import datetime
    import re

    import scipy
    import torch

    result = run(tiny(), output_dir=tmp_path)
    attrs = read_results(result.path, datasets=False)["attrs"]
    assert attrs["torch_version"] == torch.__version__
    assert attrs["scipy_version"] == scipy.__version__ and attrs["numpy_version"] == np.__version__
    assert attrs["device"] == "cpu" and attrs["host"]
    assert re.fullmatch(r"([0-9a-f]{40})?", attrs["git_commit"])  # empty outside a checkout
    made = datetime.datetime.fromisoformat(attrs["date_utc"])
    assert made.utcoffset() == datetime.timedelta(0)
    assert abs((datetime.datetime.now(datetime.timezone.utc) - made).total_seconds()) < 600
    again = run(tiny(), output_dir=tmp_path)  # provenance never changes which run a folder holds
    assert again["snr"] == result["snr"]


@pytest.mark.parametrize("rng", ["mt19937", "philox"])
def test_white_noise_streams_give_the_theoretical_snr_within_the_exact_interval(tmp_path, rng):
    """Both white-noise streams estimate the SNR that the linear chain gives in closed form:
    the exact 99.9% interval of the sampled estimate covers the theoretical value."""
    linear = ("render.method=sum", "render.beta=10", "tensorboard=false")
    theory = run(tiny(*linear, "estimator=theoretical"), output_dir=tmp_path / "theory")
    sampled = run(
        tiny(*linear, "n_images=2000", "estimator.level=0.999", f"background.rng={rng}"),
        output_dir=tmp_path / rng,
    )
    assert sampled["ci_low"] <= theory["snr"] <= sampled["ci_high"]
    assert sampled["ci_high"] - sampled["ci_low"] < 0.5 * theory["snr"]  # an informative test


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_save_and_resume_like_ctrl_c(tmp_path, monkeypatch, name):
    """A batch scheduler's SIGTERM (or a closed terminal's SIGHUP) in the middle of a step:
    the run checkpoints whole steps, says which signal stopped it, and a rerun resumes to the
    uninterrupted numbers."""
    from torchstereo.runner import RunInterrupted

    number = getattr(signal, name)
    overrides = [*OBSERVER_RUNS["stereo_v"], "tensorboard=false", "batch_size=40"]
    overrides.append("checkpoint_every=3")
    reference = run(tiny(*overrides), output_dir=tmp_path / "reference")
    original = Schedule.indices

    def stopping(self, step, rank):
        if step == 4:
            os.kill(os.getpid(), number)
        return original(self, step, rank)

    monkeypatch.setattr(Schedule, "indices", stopping)
    with pytest.raises(RunInterrupted, match=f"stopped by {name}") as stop:
        run(tiny(*overrides), output_dir=tmp_path / "resumed")
    assert stop.value.signal_number == number
    assert (tmp_path / "resumed" / "checkpoints" / "rank0.pt").exists()
    assert signal.getsignal(number) in (signal.SIG_DFL, signal.default_int_handler)  # restored
    monkeypatch.setattr(Schedule, "indices", original)
    resumed = run(tiny(*overrides), output_dir=tmp_path / "resumed")
    assert (resumed["snr"], resumed["ci_low"]) == (reference["snr"], reference["ci_low"])

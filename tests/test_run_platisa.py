"""The Platiša et al. volumetric CHOs (ssCHO, msCHO a/b/c, vCHO) through the run layer."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import torch

from torchstereo.channels import PlatisaCHO
from torchstereo.config import TRAINING_STREAMS, ConfigError, compose
from torchstereo.engine.grid import build_points
from torchstereo.engine.outputs import fingerprint
from torchstereo.engine.training import training_point
from torchstereo.io.checkpoint import load_checkpoint
from torchstereo.io.results import read_results
from torchstereo.runner import run
from torchstereo.volumes import display_to_data

SMALL = ["size=16", "progress=false", "batch_size=250", "log_every=0", "tensorboard=false"]
CHANNELS = {"sscho": "ss", "mscho_a": "msa", "mscho_b": "msb", "mscho_c": "msc", "vcho": "v"}
OUTPUTS = {"ss": 4, "msa": 16, "msb": 16, "msc": 64, "v": 4}  # 16 slices, 4 channels


def tiny(*overrides: str):
    return compose(
        [*SMALL, "experiment=platisa_cho", "channels.n_channels=4", "channels.width=5", *overrides]
    )


def white_exact(design: str) -> float:
    """The library's analytic SNR of the design for the run's signal in N(0, 1) voxels."""
    signal = build_points(tiny("channels=vcho", "background=white"))[0].observer.signal
    delta = signal.volume().double()
    total = float(display_to_data(0.01)) * (2 * math.pi * 3.0) ** 1.5  # a·(2πσ²)^(3/2)
    assert math.isclose(float(delta.sum()), total, rel_tol=1e-3)
    cho = PlatisaCHO(design=design, n_channels=4, width=5.0, shape=16)
    eye = torch.sparse.spdiags(torch.ones(16**3, dtype=torch.float64), torch.tensor([0]),
                               (16**3, 16**3))  # fmt: skip
    return math.sqrt(cho.snr2(delta, eye))


def _name(design: str) -> str:
    return next(name for name, d in CHANNELS.items() if d == design)


@pytest.mark.parametrize("name", ["sscho", "mscho_c", "vcho"])
def test_single_stage_designs_compose_with_their_p(name):
    pipe = build_points(tiny(f"channels={name}"))[0].observer
    assert pipe.p == pipe.p_accumulated == OUTPUTS[CHANNELS[name]]
    assert pipe.views == 16  # the slices


@pytest.mark.parametrize("design", ["ss", "msa", "msb", "msc", "v"])
def test_exact_white_noise_snr_equals_the_library(design, tmp_path):
    cfg = tiny(f"channels={_name(design)}", "background=white", "display=identity",
               "estimator=theoretical")  # fmt: skip
    result = run(cfg, output_dir=tmp_path)
    assert result["p"] == OUTPUTS[design]
    assert result["snr"] == pytest.approx(white_exact(design), rel=1e-9)
    if design in ("msa", "msb"):
        assert not (tmp_path / "train").exists()  # fitted on the analytic moments
        stored = read_results(result.path)
        assert tuple(stored["slice_templates"].shape) == (16, 4)  # one per slice, in results
        assert "templates: null" in stored["attrs"]["config"]  # the config is left as given


def test_two_stage_design_trains_on_independent_streams_and_resumes(tmp_path):
    overrides = ("channels=mscho_b", "background=white", "display=identity", "n_images=1500",
                 "channels.n_train=600")  # fmt: skip
    training = training_point(build_points(tiny(*overrides), tmp_path)[0])
    assert training.observer.class_streams == dict(zip(("absent", "present"), TRAINING_STREAMS))
    result = run(tiny(*overrides, "keep_checkpoints=true"), output_dir=tmp_path)
    key = fingerprint(training.cfg) + "train--world1"
    state = load_checkpoint(tmp_path / "checkpoints" / "train-rank0.pt", fingerprint=key)
    moments = state["accumulators"]
    assert {acc["p"] for acc in moments.values()} == {4 * 16}  # first stage: 4 LG × 16 slices
    assert {acc["n"] for acc in moments.values()} == {600}
    assert tuple(read_results(result.path)["slice_templates"].shape) == (16, 4)
    # The sampled SNR of the trained templates is close to the exact optimum of the design:
    # within the estimate's sampling error (4 SE from its interval) plus the training loss.
    exact = white_exact("msb")
    se = (result["ci_high"] - result["ci_low"]) / (2 * 1.96)
    assert exact - 4 * se - 0.05 * exact < result["snr"] < exact + 4 * se
    # A second call reads both the training and the main run back: same numbers.
    again = run(tiny(*overrides, "keep_checkpoints=false"), output_dir=tmp_path)
    assert again["snr"] == result["snr"]


def test_sampled_single_stage_design_within_interval_of_exact(tmp_path):
    result = run(tiny("channels=vcho", "background=white", "display=identity", "n_images=1500",
                      "estimator.level=0.999"), output_dir=tmp_path)  # fmt: skip
    assert result["ci_low"] < white_exact("v") < result["ci_high"]


def test_platisa_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="render=volume"):
        build_points(tiny("channels=vcho", "render=mip"))
    with pytest.raises(ConfigError, match="n_depth_channels applies to design=msc"):
        build_points(tiny("channels=vcho", "+channels.n_depth_channels=2"))
    with pytest.raises(ConfigError, match="channels.design must be one of"):
        build_points(tiny("channels=vcho", "channels.design=w"))
    untrained = build_points(tiny("channels=mscho_a"))[0].observer
    assert untrained.needs_training and untrained.p == 16
    with pytest.raises(ValueError, match="fit the two-stage readout first"):
        untrained(range(2), seed=0)
    with pytest.raises(ConfigError, match="templates must have shape"):
        build_points(tiny("channels=mscho_a", "channels.templates=[[1.0, 2.0]]"))
    with pytest.raises(ConfigError, match="multirun"):
        run(tiny("channels=mscho_a", "+sweep.amplitude=[0.01,0.02]"), output_dir=tmp_path)
    with pytest.raises(ConfigError, match="n_train"):
        build_points(tiny("channels=mscho_a", "channels.n_train=1"))


def test_class_streams_are_checked():
    with pytest.raises(ConfigError, match="class_streams"):
        build_points(tiny("channels=vcho", "+class_streams=[1, 1]"))
    with pytest.raises(ConfigError, match="class_streams"):
        build_points(tiny("channels=vcho", "+class_streams=[0]"))


def test_training_needs_room_in_a_user_volume_file(tmp_path):
    import numpy as np

    path = tmp_path / "volumes.npy"
    np.save(path, np.random.default_rng(0).normal(size=(200, 16, 16, 16)).astype(np.float32))
    cfg = tiny("channels=mscho_a", "background=file", f"background.path={path}", "n_images=10",
               "channels.n_train=40", "display=identity")  # fmt: skip
    with pytest.raises(ConfigError, match="background.streams >= 4"):
        run(cfg, output_dir=tmp_path / "run")
    # four blocks of 50: absent, present, and the two training classes
    cfg = tiny("channels=mscho_a", "background=file", f"background.path={path}", "n_images=40",
               "background.streams=4", "channels.n_train=40", "display=identity")  # fmt: skip
    result = run(cfg, output_dir=tmp_path / "run")
    assert result["p"] == 16
    assert tuple(read_results(result.path)["slice_templates"].shape) == (16, 4)


def test_run_is_callable_from_the_package_in_a_fresh_interpreter():
    code = (
        "import torchstereo.runner\n"
        "from torchstereo import compose, run\n"
        "assert callable(run) and run is torchstereo.runner.run\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    subprocess.run([sys.executable, "-c", "from torchstereo import run; assert callable(run)"],
                   check=True)  # fmt: skip

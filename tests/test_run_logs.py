"""What a run tells its user: the log file's name, SNR lines that name their point, one
throughput definition, the estimate phase, a read-back's SNR, TensorBoard hparams, and the
notebook use of ``run(cfg)`` (a folder per configuration)."""

from __future__ import annotations

import logging
import re
import subprocess
import sys
from pathlib import Path

import pytest

from torchstereo.config import NON_SEMANTIC_KEYS, compose
from torchstereo.engine.grid import sweep_configs
from torchstereo.engine.outputs import hparams, point_label
from torchstereo.io.results import read_results
from torchstereo.io.tensorboard import flat_hparams
from torchstereo.runner import default_output_dir, run

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "experiment=stereo_v_white",
    "size=8",
    "n_images=200",
    "batch_size=100",
    "progress=false",
    "log_every=0",
]
RATE = re.compile(
    r"(?P<images>[\d,]+) images in (?P<wall>[\d.]+) s wall, (?P<rate>[\d,]+) images/s "
    r"\(loop only: (?P<loop>[\d,]+) images/s\)"
)


def _number(text: str) -> float:
    return float(text.replace(",", ""))


def test_command_line_logs_to_torchstereo_log_with_named_points(tmp_path):
    folder = tmp_path / "run"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "torchstereo",
            *TINY,
            "tensorboard=false",
            "display=noise",
            f"hydra.run.dir={folder}",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert [p.name for p in folder.glob("*.log")] == ["torchstereo.log"]
    text = (folder / "torchstereo.log").read_text()
    (line,) = [line for line in text.splitlines() if "SNR = " in line]
    assert "Stereo_V [background=WhiteNoise, beta=30, amplitude=0.07," in line
    assert "display=noise" in line  # an override of this job names the point too
    assert "400 images streamed in" in text  # the estimate phase is announced, and timed
    assert "1 point estimated and written in" in text
    match = RATE.search(line)
    assert match is not None and _number(match["images"]) == 400


def test_one_throughput_definition_and_the_read_back(tmp_path, caplog):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    with caplog.at_level(logging.INFO, logger="torchstereo"):
        result = run(compose([*TINY, "log_every=100"]), output_dir=tmp_path)
    images = 2 * 200  # both classes
    timing = result.timing
    assert timing["images_per_s"] == pytest.approx(images / timing["wall_s"])
    assert timing["loop_images_per_s"] == pytest.approx(images / timing["total_s"])
    assert timing["wall_s"] >= timing["total_s"] + timing["estimate_s"] - 1e-6
    (line,) = [r.getMessage() for r in caplog.records if "SNR = " in r.getMessage()]
    match = RATE.search(line)
    assert _number(match["images"]) == images
    assert float(match["wall"]) == pytest.approx(timing["wall_s"], abs=0.05)
    assert _number(match["rate"]) == pytest.approx(timing["images_per_s"], rel=1e-3, abs=1)
    assert _number(match["loop"]) == pytest.approx(timing["loop_images_per_s"], rel=1e-3, abs=1)
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    final = events.Scalars("throughput/images_per_s")[-1]
    assert final.step == 200  # the final point: both classes over the wall time to the estimate
    assert final.value == pytest.approx(timing["images_per_s"], rel=1e-6)
    stored = read_results(result.path)["timing"]
    assert stored["images_per_s"] == pytest.approx(timing["images_per_s"])

    caplog.clear()  # a read-back says the stored SNR
    with caplog.at_level(logging.INFO, logger="torchstereo"):
        again = run(compose([*TINY, "log_every=100"]), output_dir=tmp_path)
    assert again["snr"] == result["snr"]
    (line,) = [r.getMessage() for r in caplog.records if "SNR = " in r.getMessage()]
    assert f"SNR = {result['snr']:.4f}" in line and "read back from" in line


def test_sweep_points_have_distinct_labels():
    cfg = compose(["experiment=fig10", "n_images=100"])
    labels = [point_label(point) for _, point in sweep_configs(cfg)]
    assert len(set(labels)) == len(labels) == 20
    assert "Stereo_V [background=WhiteNoise, beta=20, amplitude=0.08]" in labels


def test_hparams_carry_every_semantic_key():
    base = hparams(compose(["display=quantize"]))
    other = hparams(compose(["display=quantize", "display.bits=4", "estimator.level=0.9"]))
    assert base["display"] == "Quantize" and base["display.bits"] == 8
    assert {k for k in base if base[k] != other[k]} == {"display.bits", "estimator.level"}
    for key in NON_SEMANTIC_KEYS:
        assert not any(k == key or k.startswith(f"{key}.") for k in base), key
    channels = hparams(compose(["channels=laguerre_gauss"]))
    assert channels["channels"] == "ChannelSpec" and channels["channels.n_channels"] == 10


def test_flat_hparams():
    nested = {
        "a": {"_target_": "x.Y", "b": 1, "c": [1, 2]},
        "d": None,
        "e": [{"_target_": "x.Z", "f": 2.0}],
    }
    assert flat_hparams(nested) == {
        "a": "Y",
        "a.b": 1,
        "a.c": "[1, 2]",
        "d": "None",
        "e.0": "Z",
        "e.0.f": 2.0,
    }


def test_default_run_folder_is_derived_from_the_configuration(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = compose([*TINY, "tensorboard=false"])
    second = compose([*TINY, "tensorboard=false", "render.beta=10"])
    assert default_output_dir(first) == default_output_dir(compose([*TINY, "progress=true"]))
    assert default_output_dir(first) != default_output_dir(second)
    a, b = run(first), run(second)  # the second no longer collides with the first
    assert a.path.parent != b.path.parent
    assert a.path.parent.resolve() == (tmp_path / default_output_dir(first)).resolve()
    assert read_results(b.path)["snr"]["snr"] == b["snr"]


def test_an_interval_of_zero_width_at_zero_says_why():
    from torchstereo.engine.outputs import snr_text

    base = dict(snr=0.0, level=0.95, ci_low=0.0, rank=2048, p=2048)
    empty = snr_text({**base, "ci_high": 0.0, "estimator": "unknown_means"})
    assert "interval [0.0000, 0.0000]" in empty and "below its 2.5% point at SNR = 0" in empty
    assert "\n" not in empty
    assert "below its" not in snr_text({**base, "ci_high": 0.3, "estimator": "unknown_means"})
    # an analytic SNR of 0 (no signal) is exact, not an empty interval
    assert "below its" not in snr_text({**base, "ci_high": 0.0, "estimator": "theoretical"})
    assert "5% point" in snr_text({**base, "level": 0.9, "ci_high": 0.0, "estimator": "x"})

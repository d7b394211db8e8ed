"""observe() in memory builds its stages from its arguments and the stages' own files, with no
run configuration: the same numbers, bit for bit, as the composed ``experiment=user_images``,
and neither Hydra's composition nor Hydra itself."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from torchstereo import observe
from torchstereo.config import ConfigError, conf_files, load_stage

#: An override that changes nothing in memory: it makes observe() compose the configuration.
COMPOSE = ["tensorboard=false"]


def classes(rng, shape, n=240, amplitude=0.3):
    absent = rng.normal(size=(n, *shape)).astype(np.float32)
    present = (rng.normal(size=(n, *shape)) + amplitude).astype(np.float32)
    return absent, present


def assert_same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key, value in a.items():
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(b[key]), key
        else:
            assert b[key] == value, key


CASES = {
    "pixels": {},
    "laguerre-gauss-keys": {"channels": {"kind": "laguerre_gauss", "n_channels": 3}},
    "dense-dog-internal-noise": {"channels": {"kind": "dense_dog", "internal_noise_std": 0.5}},
    "gabor": {"channels": "gabor"},
    "auto-width-from-signal": {
        "channels": {"kind": "laguerre_gauss", "n_channels": 3, "width": "auto"},
        "signal": {"kind": "gaussian2d", "amplitude": 0.3, "variance": 2.0},
    },
    "npwe": {"observer": "npwe", "eye_filter": {"pixel_size": 0.5}},
    "roi-centre-level": {"roi": 4, "center": (3.0, 4.0), "level": 0.9},
    "repeated-splits": {"n_splits": 2, "n_images": 90},
    "given-test-images": {"test": "given"},
    "volumes-two-stage": {"layout": "volumes", "channels": {"kind": "mscho_a", "n_train": 60}},
}


@pytest.mark.parametrize("keys", CASES.values(), ids=CASES.keys())
def test_typed_stages_give_the_numbers_of_the_composed_configuration(keys):
    rng = np.random.default_rng(21)
    keys = dict(keys)
    shape = (3, 6, 6) if keys.get("layout") == "volumes" else (8, 8)
    absent, present = classes(rng, shape)
    if keys.get("test") == "given":
        keys["test"] = classes(rng, shape, n=80)
    typed = observe(absent, present, **keys)
    composed = observe(absent, present, overrides=COMPOSE, **keys)
    assert math.isfinite(typed.snr["snr"]) and 0 < typed.auc < 1
    for got, want in zip((typed, *typed.splits), (composed, *composed.splits)):
        assert_same(got.snr, want.snr)
        assert_same(got.decision, want.decision)
        np.testing.assert_array_equal(got.t_absent, want.t_absent)
        np.testing.assert_array_equal(got.t_present, want.t_present)
        np.testing.assert_array_equal(got.template, want.template)
    if composed.study is not None:
        assert typed.study["snr"]["mean"] == composed.study["snr"]["mean"]


@pytest.mark.parametrize("keys", CASES.values(), ids=CASES.keys())
def test_the_chain_reads_the_given_arrays_in_place_and_never_writes_them(keys):
    """On the CPU the passes read views of the user's arrays (no copy into a buffer), so every
    stage must leave its input as it was: the arrays are the same, bit for bit, afterwards."""
    rng = np.random.default_rng(23)
    keys = dict(keys)
    shape = (3, 6, 6) if keys.get("layout") == "volumes" else (8, 8)
    arrays = list(classes(rng, shape))
    if keys.get("test") == "given":
        keys["test"] = classes(rng, shape, n=80)
        arrays += list(keys["test"])
    before = [a.copy() for a in arrays]
    observe(arrays[0], arrays[1], **keys)
    for got, want in zip(arrays, before, strict=True):
        np.testing.assert_array_equal(got, want)


def test_in_memory_composes_nothing(monkeypatch):
    import torchstereo.config
    from torchstereo.images.observe import _composed_bytes

    _composed_bytes.cache_clear()  # (a configuration composed by an earlier test is cached)

    def refuse(*args, **kwargs):
        raise AssertionError("composed a configuration")

    monkeypatch.setattr(torchstereo.config, "compose", refuse)
    rng = np.random.default_rng(22)
    absent, present = classes(rng, (6, 6))
    assert math.isfinite(observe(absent, present, channels="laguerre_gauss").snr["snr"])
    with pytest.raises(AssertionError, match="composed"):  # the patch is the one observe() uses
        observe(absent, present, overrides=COMPOSE)


def test_in_memory_never_imports_hydra():
    code = (
        "import sys, numpy as np\n"
        "from torchstereo import observe\n"
        "rng = np.random.default_rng(0)\n"
        "a = rng.normal(size=(200, 6, 6)).astype(np.float32)\n"
        "r = observe(a, a + np.float32(0.3), channels='dense_dog')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'hydra'))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize(
    ("group", "name"),
    [("channels", "gabor"), ("estimator", "known_difference"), ("display", "noise")],
)
def test_a_stage_file_reads_as_written(group, name):
    written = yaml.safe_load((conf_files() / group / f"{name}.yaml").read_text())
    assert dict(load_stage(group, name)) == written


def test_a_stage_file_that_cannot_stand_alone_is_refused():
    with pytest.raises(ConfigError, match="there is no channels option 'lg'"):
        load_stage("channels", "lg")
    with pytest.raises(ConfigError, match="reads other keys of a run configuration"):
        load_stage("render", "given")  # layout: ${images.layout}


def test_typed_settings_are_those_of_the_composed_configuration():
    """The run-level values observe() reads from the experiment's file are those the composed
    configuration gives (the keys observe() sets itself aside)."""
    from torchstereo.config import compose
    from torchstereo.images.observe import _user_images_experiment
    from torchstereo.settings import RunSettings

    own = {"n_images": 50, "seed": 3, "batch_size": 7, "tensorboard": False, "progress": False}
    typed = RunSettings.from_config(_user_images_experiment()).replace(**own)
    cfg = compose(["experiment=user_images", "images.absent=a", "images.present=b"])
    assert typed == RunSettings.from_config(cfg).replace(**own)

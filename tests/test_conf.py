"""Every config composes and instantiates; config mistakes fail before any work."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from torchstereo.config import ConfigError, compose, conf_files
from torchstereo.engine.grid import build_points


def _options(group: str) -> list[str]:
    files = (conf_files() / group).iterdir()
    return sorted(f.name.removesuffix(".yaml") for f in files if f.name.endswith(".yaml"))


EXPERIMENTS = _options("experiment")
OBSERVERS = _options("observer")


def test_config_folder_lists_the_paper_experiments():
    assert {
        "stereo_v_lumpy",
        "stereo_v_white",
        "ideal2d_convergence",
        "stereo_2d_validation",
        "kprime",
        "ideal3d",
    } <= set(EXPERIMENTS)
    assert {"ideal2d_t", "ideal2d_e", "stereo_2d", "stereo_v", "ideal3d"} <= set(OBSERVERS)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_instantiates(experiment, tmp_path):
    overrides = [f"experiment={experiment}"]
    if OmegaConf.is_missing(compose(overrides).background, "path"):
        import numpy as np  # the user's own volumes: a stand-in file

        volumes = np.random.default_rng(0).normal(size=(64, 32, 32, 32)).astype(np.float32)
        np.save(tmp_path / "volumes.npy", volumes)  # constant data would be refused
        overrides += [f"background.path={tmp_path / 'volumes.npy'}", "n_images=32"]
        overrides += ["background.standardize=false"]  # constant data cannot be standardized
    if "images" in compose(overrides):  # the user's own images: two stand-in stacks
        import numpy as np

        rng = np.random.default_rng(1)
        for name in ("absent", "present"):
            np.save(tmp_path / f"{name}.npy", rng.normal(size=(40, 4, 4)).astype(np.float32))
            overrides.append(f"images.{name}={tmp_path / f'{name}.npy'}")
    cfg = compose(overrides)
    pipe = build_points(cfg)[0].observer
    assert pipe.p >= 1
    assert pipe.name == cfg.observer.name


@pytest.mark.parametrize("observer", [o for o in OBSERVERS if o != "ideal3d"])
def test_every_observer_instantiates(observer):
    pipe = build_points(compose([f"observer={observer}"]))[0].observer
    expected_views = 2 if observer.startswith("stereo") else 1
    assert pipe.views == expected_views
    assert pipe.p == expected_views * 32 * 32


def test_paper_defaults():
    cfg = compose(["experiment=stereo_v_lumpy"])
    assert cfg.n_images == 30000 and cfg.size == 32
    assert cfg.render.method == "mip" and cfg.render.n_cameras == 2
    assert cfg.render.axis == [0.0, 1.0, 0.0]
    assert cfg.background.n_lumps == 800 and cfg.background.lump_variance == 3.0
    assert cfg.signal.variance == 3.0
    assert cfg.estimator.pinv.atol is None and cfg.estimator.pinv.rtol is None  # structural
    pipe = build_points(cfg)[0].observer
    assert pipe.p == 2048
    assert pipe.signal.amplitude == pytest.approx(0.07 * 255 / 32)


def test_short_overrides_reach_the_stages():
    cfg = compose(
        ["n_images=2000", "seed=1", "render.beta=10", "signal.amplitude=0.07", "background=lumpy"]
    )
    pipe = build_points(cfg)[0].observer
    assert float(pipe.renderer.rig.beta) == 10.0
    assert type(pipe.background).__name__ == "Lumpy"
    data = build_points(compose(["signal.units=data", "signal.amplitude=0.5"]))[0].observer
    assert data.signal.amplitude == 0.5


def test_beta_zero_stereo_accumulates_one_view():
    pipe = build_points(compose(["render.beta=0"]))[0].observer
    assert pipe.accumulated_views == 1 and pipe.p == 2048 and pipe.p_accumulated == 1024
    assert build_points(compose(["render.beta=10"]))[0].observer.accumulated_views == 2


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["n_images=0"], "n_images"),
        (["n_images=100"], "needs at least"),
        (["observer=ideal2d_e", "n_images=500"], "needs at least"),
        (["render.alpha=1.5", "render=absorption"], "alpha"),
        (["render.method=bogus"], "method"),
        (["signal.variance=-1"], "signal.variance"),
        (["signal.units=inches"], "signal.units"),
        (["estimator.level=1.5"], "estimator.level"),
        (["observer=ideal3d"], "roi"),
        (["observer=ideal2d_t", "render=mip", "render.n_cameras=1"], "linear"),
        (["observer=ideal2d_e", "render=mip", "signal=gaussian3d"], "unknown_means"),
        (["roi=99"], "roi"),
        (["seed=-3"], "seed"),
    ],
)
def test_config_mistakes_fail_before_any_work(overrides, match, monkeypatch):
    def no_plan(self):
        raise AssertionError("a plan was built for a configuration that is refused")

    from torchstereo.render import Renderer

    monkeypatch.setattr(Renderer, "build", no_plan)  # seconds at 128³: not before the checks
    with pytest.raises(ConfigError, match=match):
        build_points(compose(overrides))


def test_unknown_group_option_is_a_hydra_error():
    from hydra.errors import MissingConfigException

    with pytest.raises(MissingConfigException):
        compose(["background=plaid"])

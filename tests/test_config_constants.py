"""The constant lists of torchstereo.config against the YAML files that repeat them."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from torchstereo.config import (
    NON_SEMANTIC_KEYS,
    NON_SEMANTIC_SUBKEYS,
    PLATISA_DESIGNS,
    PLATISA_TWO_STAGE_DESIGNS,
    compose,
)
from torchstereo.runs import CHO_LABELS

CONF = Path(__file__).resolve().parent.parent / "conf"


def test_run_folder_names_hold_every_key_of_the_fingerprint():
    """The folder-name exclusions are exactly the keys the fingerprint leaves out (and the
    sub-keys of fabric): a key that changes the numbers always names a different folder, and
    a switch such as tensorboard=false resumes the same run (NON_SEMANTIC_KEYS docstring)."""
    node = OmegaConf.load(CONF / "config.yaml").hydra.job.config.override_dirname
    excluded = list(node.exclude_keys)
    assert len(excluded) == len(set(excluded))
    top_level = {key for key in excluded if "." not in key}
    assert top_level == set(NON_SEMANTIC_KEYS)
    below = {key for key in excluded if key.split(".")[0] not in NON_SEMANTIC_KEYS}
    assert below == set(NON_SEMANTIC_SUBKEYS)
    cfg = compose()
    missing = object()
    for key in excluded:  # a misspelt key would silently put its value in folder names
        assert OmegaConf.select(cfg, key, default=missing) is not missing, key
    for key in NON_SEMANTIC_KEYS:
        assert key in cfg, key


def test_sweep_folder_is_named_by_its_semantic_overrides():
    from torchstereo.config import sweep_name

    first = sweep_name(["render.beta=0,10", "experiment=stereo_v_white", "progress=false"])
    again = sweep_name(["experiment=stereo_v_white", "tensorboard=false", "render.beta=0,10"])
    assert first == again == "experiment=stereo_v_white,render.beta=0,10"
    assert sweep_name(["fabric.devices=2"]) == "default"
    assert "/" not in sweep_name(["background.path=/data/v.npy"])


def test_platisa_designs_have_one_config_option_each():
    designs = {}
    for path in sorted((CONF / "channels").glob("*.yaml")):
        node = OmegaConf.load(path)
        if str(node.get("_target_", "")).endswith(".PlatisaSpec"):
            designs[path.stem] = str(node.design)
    assert sorted(designs.values()) == sorted(PLATISA_DESIGNS)
    assert set(PLATISA_TWO_STAGE_DESIGNS) < set(PLATISA_DESIGNS)
    two_stage = {name for name, design in designs.items() if design in PLATISA_TWO_STAGE_DESIGNS}
    for name in two_stage:  # templates can be given; null fits them first
        assert "templates" in OmegaConf.load(CONF / "channels" / f"{name}.yaml"), name
    assert set(CHO_LABELS) == set(PLATISA_DESIGNS)


def test_mip_taps_is_the_renderers_argument_not_a_config_key():
    """The gathers give the same pixels (tests/test_render_slab.py): which one runs is the
    renderer's choice (its constructor argument), so the configs have no key for it."""
    import pytest
    from hydra.errors import ConfigCompositionException
    from hydra.utils import instantiate

    assert instantiate(compose(["render.beta=30"]).render).mip_taps == "auto"
    with pytest.raises(ConfigCompositionException, match="render.mip_taps"):
        compose(["render.beta=30", "render.mip_taps=plan"])


def test_plan_cache_reaches_the_renderer_but_not_the_fingerprint(tmp_path):
    """A cached plan equals the built one (tests/test_render_plan_cache.py), so where plans
    are kept changes no fingerprint, folder name or hparams row."""
    from hydra.utils import instantiate

    from torchstereo.config import sweep_name
    from torchstereo.engine.outputs import fingerprint, hparams

    base = compose(["render.beta=30"])
    off = compose(["render.beta=30", "render.plan_cache=false"])
    folder = compose(["render.beta=30", f"render.plan_cache={tmp_path}"])
    assert instantiate(off.render)._plan_cache is None
    assert instantiate(folder.render)._plan_cache == tmp_path
    assert fingerprint(base) == fingerprint(off) == fingerprint(folder)
    assert "render.plan_cache" not in hparams(folder)
    assert sweep_name(["render.plan_cache=false", "render.beta=30"]) == "render.beta=30"


def test_a_semantic_default_keeps_the_fingerprints_of_runs_made_before_its_key():
    """``background.rng`` came after runs were fingerprinted without it: at its default it is
    left out (the same hash as a configuration without the key), any other value enters."""
    from omegaconf import open_dict

    from torchstereo.config import SEMANTIC_DEFAULTS
    from torchstereo.engine.outputs import fingerprint

    assert SEMANTIC_DEFAULTS == {"background.rng": "mt19937"}
    base = compose(["experiment=stereo_v_white"])
    assert base.background.rng == "mt19937"  # conf/background/white.yaml states the default
    before = base.copy()
    with open_dict(before):
        del before.background["rng"]  # the configuration as composed before the key existed
    assert fingerprint(base) == fingerprint(before)
    philox = compose(["experiment=stereo_v_white", "background.rng=philox"])
    assert fingerprint(philox) != fingerprint(base)
    lumpy = compose(["experiment=stereo_v_lumpy"])
    assert "rng" not in lumpy.background  # other backgrounds have no such key

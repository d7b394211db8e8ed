"""The constant lists of torchstereo.config against the YAML files that repeat them."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from torchstereo.config import (
    NON_SEMANTIC_KEYS,
    PLATISA_DESIGNS,
    PLATISA_TWO_STAGE_DESIGNS,
    compose,
)
from torchstereo.report import CHO_LABELS

CONF = Path(__file__).resolve().parent.parent / "conf"


def test_run_folder_names_leave_out_the_non_semantic_keys():
    """Keys that never change the numbers never name a different run folder (a switch such
    as tensorboard=false resumes the same run); the folder-name list may leave out more keys
    (batch_size, fabric, ...), which the fingerprint still sees (NON_SEMANTIC_KEYS docstring)."""
    node = OmegaConf.load(CONF / "config.yaml").hydra.job.config.override_dirname
    excluded = list(node.exclude_keys)
    assert len(excluded) == len(set(excluded))
    assert set(NON_SEMANTIC_KEYS) - {"output_dir"} <= set(excluded)
    cfg = compose()
    missing = object()
    for key in excluded:  # a misspelt key would silently put its value in folder names
        assert OmegaConf.select(cfg, key, default=missing) is not missing, key
    for key in NON_SEMANTIC_KEYS:
        assert key in cfg, key


def test_platisa_designs_have_one_config_option_each():
    designs = {}
    for path in sorted((CONF / "channels").glob("*.yaml")):
        node = OmegaConf.load(path)
        if str(node.get("_target_", "")).endswith(".PlatisaSpec"):
            designs[path.stem] = str(node.design)
    assert sorted(designs.values()) == sorted(PLATISA_DESIGNS)
    assert set(PLATISA_TWO_STAGE_DESIGNS) < set(PLATISA_DESIGNS)
    two_stage = {name for name, design in designs.items() if design in PLATISA_TWO_STAGE_DESIGNS}
    for name in two_stage:  # the fitted templates go into the config
        assert "templates" in OmegaConf.load(CONF / "channels" / f"{name}.yaml"), name
    assert set(CHO_LABELS) == set(PLATISA_DESIGNS)

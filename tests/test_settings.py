"""RunSettings: the run's keys read once from the configuration, typed, with one declaration
of unit, range and meaning each."""

from __future__ import annotations

import dataclasses

import pytest
from omegaconf import OmegaConf

from torchstereo.config import ConfigError, compose, conf_files
from torchstereo.settings import RunSettings, setting_docs


def test_the_settings_defaults_are_the_configuration_defaults():
    yaml = OmegaConf.create((conf_files() / "config.yaml").read_text())
    for item in dataclasses.fields(RunSettings):
        if "unit" not in item.metadata:
            continue
        default = (
            item.default if item.default is not dataclasses.MISSING else item.default_factory()
        )
        stored = yaml[item.name]
        stored = tuple(stored) if OmegaConf.is_list(stored) else stored
        assert default == stored, item.name


def test_from_config_reads_every_setting_and_the_given_images_interval():
    cfg = compose(["n_images=123", "batch_size=7", "report_at=[10,20]", "seed=5"])
    settings = RunSettings.from_config(cfg)
    assert (settings.n_images, settings.batch_size, settings.seed) == (123, 7, 5)
    assert settings.report_at == (10, 20) and settings.auc_interval == "delong"
    given = compose(["experiment=user_images", "images.auc_interval=bootstrap"])
    assert RunSettings.from_config(given).auc_interval == "bootstrap"
    assert settings.replace(paired_blocks=17).paired_blocks == 17  # 123 // 7 blocks at most


@pytest.mark.parametrize(
    "changes, message",
    [({"batch_size": 0}, "batch_size must be an integer >= 1, got 0"),
     ({"batch_size": 2.5}, "batch_size must be an integer >= 1, got 2.5"),
     ({"seed": 2**64}, "seed must be an integer in [0, 2**64)"),
     ({"seed": True}, "seed must be an integer in [0, 2**64)"),
     ({"progress": "yes"}, "progress must be true or false, got 'yes'"),
     ({"max_memory_gb": float("nan")}, "max_memory_gb must be a positive number of GB"),
     ({"report_at": (10, 124)}, "report_at entries must be integers in [2, n_images], got 124"),
     ({"paired_blocks": 18}, "paired_blocks must be 0 or an integer in [2, n_images / "
      "batch_size = 17], got 18"),
     ({"jackknife_blocks": 1}, "(20 or more for a useful interval), got 1")],
)  # fmt: skip
def test_settings_that_exist_hold_valid_values(changes, message):
    valid = RunSettings(n_images=123, batch_size=7)
    with pytest.raises(ConfigError) as caught:
        valid.replace(**changes)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_a_null_count_of_images_waits_for_the_source_but_is_checked_when_given():
    assert RunSettings(n_images=None, report_at=(10**9,), paired_blocks=3).n_images is None
    with pytest.raises(ConfigError, match="n_images must be an integer >= 2, got 1"):
        RunSettings(n_images=1)


def test_the_configuration_reference_takes_the_settings_declarations():
    from torchstereo.config import conf_files
    from torchstereo.docs import documented_keys

    docs = setting_docs()
    assert "n_images" in docs and "auc_interval" not in docs  # (an images key, documented there)
    text = (conf_files() / "config.yaml").read_text(encoding="utf-8")
    reference = {doc.key: doc for doc in documented_keys(text, None)}
    for name, (meaning, unit, allowed) in docs.items():
        doc = reference[name]
        assert (doc.unit, doc.allowed) == (unit, allowed), name
        assert doc.meaning and doc.meaning == (meaning or doc.meaning), name

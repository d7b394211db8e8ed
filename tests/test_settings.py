"""RunSettings: the run's keys read once from the configuration, typed, with one declaration
of unit, range and meaning each."""

from __future__ import annotations

import dataclasses

from omegaconf import OmegaConf

from torchstereo.config import compose, conf_files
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
    assert settings.replace(paired_blocks=20).paired_blocks == 20


def test_the_configuration_reference_takes_the_settings_declarations():
    from torchstereo.docs import KEYS

    docs = setting_docs()
    assert "n_images" in docs and "auc_interval" not in docs  # (an images key, documented there)
    for name, declared in docs.items():
        assert KEYS[name] == declared, name

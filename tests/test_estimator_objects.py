"""The estimator objects: one registry, each estimator one class that the engine reads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchstereo import observe
from torchstereo.config import EstimatorSpec
from torchstereo.stats import CovarianceAccumulator, min_images, snr_unknown_means
from torchstereo.stats import estimators as module


def test_the_registry_names_every_estimator_and_the_config_builds_them():
    assert tuple(module.ESTIMATOR_TYPES) == module.ESTIMATORS
    for name, kind in module.ESTIMATOR_TYPES.items():
        built = EstimatorSpec(name=name).build()
        assert type(built) is kind and built.name == name
        assert EstimatorSpec(name=name).classes == built.classes
    pooled = EstimatorSpec(name="known_difference", pooled=True).build()
    assert pooled.classes == ("absent", "present")
    assert pooled.min_images(50) == min_images("known_difference_pooled", 50)
    assert EstimatorSpec(name="unknown_means").build().min_images(50) == 54
    with pytest.raises(ValueError, match="estimator.name must be one of"):
        EstimatorSpec(name="bayes")


def test_pooled_covariance_is_the_two_class_formula():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(40, 3)), rng.normal(size=(25, 3)) + 1.0
    a = CovarianceAccumulator(3).update(torch.from_numpy(x))
    b = CovarianceAccumulator(3).update(torch.from_numpy(y))
    direct = ((x - x.mean(0)).T @ (x - x.mean(0)) + (y - y.mean(0)).T @ (y - y.mean(0))) / 63
    np.testing.assert_allclose(module.pooled_covariance(a, b).numpy(), direct, rtol=1e-12)
    reported = module.UnknownMeans().covariance(a, b).numpy()
    np.testing.assert_allclose(reported, direct, rtol=1e-12)
    estimate = module.UnknownMeans(level=0.9).estimate(a, b)
    assert estimate.snr == snr_unknown_means(a, b, level=0.9).snr


def test_a_new_estimator_is_one_class(monkeypatch):
    """A subclass registered under a new name runs through observe() (config, checks,
    engine) with nothing else changed."""

    class HalfLevel(module.UnknownMeans):
        name = "half_level"

        def estimate(self, absent, present=None, *, delta=None):
            return snr_unknown_means(absent, present, level=0.5, pinv=self.pinv)

    monkeypatch.setitem(module.ESTIMATOR_TYPES, "half_level", HalfLevel)
    rng = np.random.default_rng(1)
    absent, present = rng.normal(size=(300, 3, 3)), rng.normal(size=(300, 3, 3)) + 0.3
    usual = observe(absent, present)
    r = observe(absent, present, overrides=["estimator.name=half_level"])
    assert r.snr["snr"] == usual.snr["snr"]
    assert r.snr["ci_high"] - r.snr["ci_low"] < 0.6 * (usual.snr["ci_high"] - usual.snr["ci_low"])

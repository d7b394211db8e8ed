"""The interval a run reports, stores and logs (docs/design.md, Statistics 9), end to end."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from torchstereo import compose, run
from torchstereo.config import ConfigError
from torchstereo.io.results import read_results

SMALL = ["size=16", "progress=false", "batch_size=250", "log_every=0", "tensorboard=false"]
LUMPY = ["experiment=stereo_v_lumpy", "n_images=1000", *SMALL]


def test_lumpy_run_reports_the_influence_interval_and_keeps_the_exact_one(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="torchstereo"):
        result = run(compose(LUMPY), output_dir=tmp_path)
    data = read_results(result.path)
    snr = data["snr"]
    assert snr["ci_method"] == "influence" and snr["interval_sample"] == 1000
    assert snr["se_ratio"] > 1.2 and snr["kurtosis_present"] > snr["kurtosis_absent"] > 0
    assert snr["ci_low"] < snr["ci_exact_low"] < snr["snr"] < snr["ci_exact_high"] < snr["ci_high"]
    # the exact interval widened about the estimate by the SE ratio
    assert snr["ci_high"] - snr["snr"] == pytest.approx(
        snr["se_ratio"] * (snr["ci_exact_high"] - snr["snr"]), rel=1e-12
    )
    assert snr["auc_from_snr_ci_low"] < snr["auc_from_snr"] < snr["auc_from_snr_ci_high"]
    # every sampled image's influence, for the paired gains
    assert data["influence/absent"].shape == data["influence/present"].shape == (1000,)
    lines = [r.getMessage() for r in caplog.records if "SNR =" in r.getMessage()]
    assert len(lines) == 1 and "(influence)" in lines[0] and "exact interval [" in lines[0]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert any("not Gaussian" in r.getMessage() for r in warnings)
    assert result["ci_method"] == "influence"


def test_white_noise_through_a_linear_chain_keeps_the_exact_interval(tmp_path):
    cfg = compose(["observer=ideal2d_e", "n_images=600", *SMALL])
    result = run(cfg, output_dir=tmp_path)
    snr = result.snr
    assert snr["ci_method"] == "exact"
    assert (snr["ci_low"], snr["ci_high"]) == (snr["ci_exact_low"], snr["ci_exact_high"])
    assert math.isfinite(snr["se_ratio"])  # the diagnostic is measured all the same
    # 600 white images: the SE ratio is 1 within about 4 standard errors of its estimate
    assert abs(snr["se_ratio"] - 1) < 4 * 0.25 * math.sqrt(24 / 600)


def test_interval_can_be_forced_and_the_sample_turned_off(tmp_path):
    forced = run(compose([*LUMPY, "estimator.interval=exact"]), output_dir=tmp_path / "exact")
    default = run(compose(LUMPY), output_dir=tmp_path / "default")
    assert forced.snr["ci_method"] == "exact"
    assert forced.snr["ci_low"] == default.snr["ci_exact_low"]
    assert forced.snr["snr"] == default.snr["snr"]
    bare = compose([*LUMPY, "estimator.interval=exact", "estimator.interval_sample=0"])
    none = run(bare, output_dir=tmp_path / "none")
    assert none.snr["ci_low"] == default.snr["ci_exact_low"]
    assert math.isnan(none.snr["se_ratio"]) and none.snr["interval_sample"] == 0
    assert "influence/absent" not in read_results(none.path)
    with pytest.raises(ConfigError, match="interval_sample=0 keeps no images"):
        run(compose([*LUMPY, "estimator.interval_sample=0"]), output_dir=tmp_path / "refused")
    with pytest.raises(ConfigError, match="estimator.interval must be one of"):
        compose_and_check([*LUMPY, "estimator.interval=jackknife"])
    with pytest.raises(ConfigError, match="interval_sample must be 0"):
        compose_and_check([*LUMPY, "estimator.interval_sample=50"])


def compose_and_check(overrides):
    from torchstereo.config import instantiate_node

    instantiate_node(compose(overrides).estimator)


def test_paired_gain_interval_from_one_grid_pass(tmp_path):
    """β = 0 and 30° on the same lumpy images: the paired interval of the gain is narrower
    than the one that treats the two SNRs as independent, by the estimated correlation."""
    from torchstereo.report import gains, load_runs

    cfg = compose(
        [
            "experiment=fig10",
            "background=lumpy",
            "n_images=1000",
            "sweep.beta=[0,30]",
            "sweep.amplitude=[0.07]",
            *SMALL,
        ]
    )
    run(cfg, output_dir=tmp_path)
    (row,) = gains(load_runs(tmp_path))
    assert 0.3 < row["paired_correlation"] < 1
    low, high = row["gain_low_influence_paired"], row["gain_high_influence_paired"]
    assert row["gain_low"] < low < row["gain"] < high < row["gain_high"]
    # the log-scale width follows from the two SEs and the correlation
    runs = {r.beta: r for r in load_runs(tmp_path)}
    s30, s0 = runs[30.0].se / runs[30.0].snr["snr"], runs[0.0].se / runs[0.0].snr["snr"]
    rho = row["paired_correlation"]
    sd = math.sqrt(s30**2 + s0**2 - 2 * rho * s30 * s0)
    assert np.log((high + 1) / (low + 1)) == pytest.approx(2 * 1.959963984540054 * sd)

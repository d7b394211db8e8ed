"""compare(): paired ΔAUC and ΔSNR of modalities on the same cases; repeated splits; the
iMRMC export and the tables."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

from torchstereo import compare, observe
from torchstereo.io.imrmc import read_imrmc
from torchstereo.stats import repeated_split_interval


def phi(x):
    return 0.5 * special.erfc(-np.asarray(x) / math.sqrt(2))


def independent_delong(xa, ya, xb, yb):
    """ΔAUC and its DeLong SE from the definition: the pair kernel over every (absent,
    present) pair, its row and column means, their 2 × 2 covariances."""

    def kernel(x, y):
        return (y[None, :] > x[:, None]) + 0.5 * (y[None, :] == x[:, None])

    ka, kb = kernel(np.asarray(xa), np.asarray(ya)), kernel(np.asarray(xb), np.asarray(yb))
    m, n = ka.shape
    v01 = np.stack([ka.mean(axis=1), kb.mean(axis=1)])  # one per absent case
    v10 = np.stack([ka.mean(axis=0), kb.mean(axis=0)])  # one per present case
    s = np.cov(v01) / m + np.cov(v10) / n
    return ka.mean() - kb.mean(), math.sqrt(s[0, 0] + s[1, 1] - 2 * s[0, 1])


def modalities(rng, n, side, contrasts, noise):
    """Cases seen by every modality (a shared latent image per case) plus each modality's own
    noise of SD ``noise[k]`` and signal of amplitude ``contrasts[k]`` in the present class."""
    shape = (n, side, side)
    latent = rng.normal(size=(2, *shape))
    out = {}
    for name, contrast, sd in zip(("a", "b"), contrasts, noise):
        own = rng.normal(size=(2, *shape)) * sd
        out[name] = (latent[0] + own[0], latent[1] + own[1] + contrast)
    return out


def test_paired_auc_difference_is_delong_on_the_returned_decision_variables():
    rng = np.random.default_rng(11)
    c = compare(modalities(rng, 240, 3, (0.35, 0.25), (0.7, 1.0)), test_fraction=0.5)
    ra, rb = c.results["a"], c.results["b"]
    delta, se = independent_delong(ra.t_absent, ra.t_present, rb.t_absent, rb.t_present)
    d = c.auc_difference[("a", "b")]
    assert d["delta"] == pytest.approx(delta, abs=1e-9)
    assert d["se"] == pytest.approx(se, abs=1e-9)
    z = d["delta"] / d["se"]
    assert d["p_value"] == pytest.approx(2 * phi(-abs(z)), abs=1e-9)
    assert d["ci_low"] == pytest.approx(delta - 1.959963984540054 * se, abs=1e-9)
    # one split for both: the same test cases
    for part in ("train_absent", "test_present"):
        np.testing.assert_array_equal(ra.split[part], rb.split[part])
    assert ra.auc == pytest.approx(d["auc_a"], abs=1e-12)


def test_paired_intervals_cover_by_simulation():
    """Per replicate the truths are exact: white images of variance 1 + σ² per pixel and a
    flat signal of amplitude a, so the trained template w has population AUC
    Φ(wᵀs / sqrt(2(1 + σ²) wᵀw)) and the population SNR is |s| / sqrt(1 + σ²). Both the
    DeLong ΔAUC and the ΔSNR intervals cover within 3.5 binomial SE of 95%."""
    rng = np.random.default_rng(12)
    side, n, contrasts, noise = 2, 300, (0.4, 0.3), (0.6, 0.9)
    replicates, covered_auc, covered_snr = 160, 0, 0
    for _ in range(replicates):
        c = compare(modalities(rng, n, side, contrasts, noise))
        true_auc, true_snr = {}, {}
        for name, contrast, sd in zip(("a", "b"), contrasts, noise):
            w = c.results[name].template
            variance = 1.0 + sd**2
            s = np.full(side * side, contrast)
            true_auc[name] = phi(w @ s / math.sqrt(2 * variance * (w @ w)))
            true_snr[name] = math.sqrt(s @ s / variance)
        d = c.auc_difference[("a", "b")]
        covered_auc += d["ci_low"] <= true_auc["a"] - true_auc["b"] <= d["ci_high"]
        e = c.snr_difference[("a", "b")]
        covered_snr += e["ci_low"] <= true_snr["a"] - true_snr["b"] <= e["ci_high"]
    tolerance = 3.5 * math.sqrt(0.95 * 0.05 / replicates)
    assert abs(covered_auc / replicates - 0.95) < tolerance, covered_auc
    assert abs(covered_snr / replicates - 0.95) < tolerance, covered_snr


def test_modalities_must_hold_the_same_cases():
    rng = np.random.default_rng(13)
    pair = modalities(rng, 100, 3, (0.3, 0.3), (1.0, 1.0))
    fewer = (pair["b"][0][:90], pair["b"][1])
    with pytest.raises(ValueError, match="do not hold the same cases"):
        compare({"a": pair["a"], "b": fewer})
    with pytest.raises(ValueError, match="at least two"):
        compare({"a": pair["a"]})
    with pytest.raises(ValueError, match="takes no n_splits"):
        compare(pair, n_splits=3)


def test_imrmc_file_holds_every_test_score_and_the_truth(tmp_path):
    rng = np.random.default_rng(14)
    c = compare(modalities(rng, 80, 3, (0.5, 0.3), (1.0, 1.0)))
    path = c.to_imrmc(tmp_path / "study.imrmc")
    parsed = read_imrmc(path)
    ra = c.results["a"]
    assert parsed.counts["N0"] == len(ra.t_absent) and parsed.counts["N1"] == len(ra.t_present)
    assert parsed.counts["NM"] == 2 and parsed.counts["NR"] == 1
    assert sum(parsed.truth.values()) == len(ra.t_present)
    scores = parsed.scores("torchstereo")
    for name, result in c.results.items():
        np.testing.assert_array_equal(scores[name][0], result.t_absent)
        np.testing.assert_array_equal(scores[name][1], result.t_present)
    cases = [f"absent{int(i)}" for i in ra.split["test_absent"]]
    assert list(parsed.absent_cases) == cases
    single = read_imrmc(ra.to_imrmc(tmp_path / "one.csv"))
    assert single.counts["NM"] == 1 and single.mismatches() == {}


def test_repeated_splits_report_each_split_and_the_corrected_interval():
    rng = np.random.default_rng(15)
    absent = rng.normal(size=(200, 3, 3))
    present = rng.normal(size=(200, 3, 3)) + 0.3
    r = observe(absent, present, n_splits=6, test_fraction=0.25)
    assert len(r.splits) == 6 and r.study["n_splits"] == 6
    one = observe(absent, present, test_fraction=0.25)
    assert (r.snr["snr"], r.snr["ci_low"], r.auc) == (one.snr["snr"], one.snr["ci_low"], one.auc)
    tests = [tuple(s.split["test_absent"]) for s in r.splits]
    assert len(set(tests)) == 6  # every split draws its own test images
    aucs = [s.auc for s in r.splits]
    expected = repeated_split_interval(aucs, n_train=300, n_test=100, level=0.95)
    for key in ("mean", "sd", "se", "ci_low", "ci_high"):
        assert r.study["auc"][key] == pytest.approx(expected[key], rel=1e-12)
    assert r.study["auc"]["mean"] == pytest.approx(np.mean(aucs), rel=1e-12)
    frame = r.to_frame()
    assert list(frame["split_index"]) == list(range(6))
    np.testing.assert_allclose(frame["auc"], aucs)


def test_forest_plot_of_a_comparison(tmp_path):
    rng = np.random.default_rng(16)
    c = compare(modalities(rng, 120, 3, (0.5, 0.3), (1.0, 1.0)))
    path = c.forest_plot(tmp_path / "forest.png")
    assert path.stat().st_size > 1000

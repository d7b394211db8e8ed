"""The delete-one-block jackknife: exact un-merging, and coverage of the paired gain interval."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchstereo import compose, run
from torchstereo.report import gains, load_runs
from torchstereo.stats import CovarianceAccumulator
from torchstereo.stats.jackknife import jackknife_interval, unmerge_moments


def _accumulator(x: np.ndarray) -> CovarianceAccumulator:
    return CovarianceAccumulator(x.shape[1]).update(torch.from_numpy(x))


def test_unmerging_a_block_gives_the_moments_of_the_rest():
    rng = np.random.default_rng(0)
    x = 1e3 + rng.normal(size=(300, 5)) @ rng.normal(size=(5, 5))  # a large common offset
    total = _accumulator(x)
    rest = unmerge_moments(total, _accumulator(x[120:180]))
    others = np.concatenate([x[:120], x[180:]])
    assert rest.n == 240
    np.testing.assert_allclose(rest.mean.numpy(), others.mean(0), rtol=1e-13)
    centred = others - others.mean(0)
    np.testing.assert_allclose(rest.scatter.numpy(), centred.T @ centred, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="at least 2"):
        unmerge_moments(total, _accumulator(x[:299]))


def test_jackknife_interval_of_a_mean_is_the_t_interval():
    values = np.random.default_rng(1).normal(size=30)
    leave_outs = [(values.sum() - v) / 29 for v in values]  # the mean without each value
    interval = jackknife_interval(values.mean(), leave_outs, level=0.9)
    from scipy.stats import t

    half = t.ppf(0.95, 29) * values.std(ddof=1) / math.sqrt(30)  # the textbook t interval
    assert interval.low == pytest.approx(values.mean() - half, rel=1e-12)
    assert interval.high == pytest.approx(values.mean() + half, rel=1e-12)


def _snr(absent: CovarianceAccumulator, present: CovarianceAccumulator) -> float:
    """Unbiased unknown-means SNR, computed here from the pooled scatter (a reference
    independent of the estimators of torchstereo.stats)."""
    m, n = absent.n, present.n
    big_n, p = m + n, absent.p
    pooled = ((absent.scatter + present.scatter) / (big_n - 2)).numpy()
    delta = (present.mean - absent.mean).numpy()
    t = float(delta @ np.linalg.solve(pooled, delta))
    snr2 = (big_n - p - 3) / (big_n - 2) * t - p * big_n / (m * n)
    return math.sqrt(max(snr2, 0.0))


def _blocks(x: np.ndarray, blocks: int) -> list[CovarianceAccumulator]:
    return [_accumulator(part) for part in np.array_split(x, blocks)]


def _merged(parts: list[CovarianceAccumulator]) -> CovarianceAccumulator:
    total = parts[0].clone()
    for part in parts[1:]:
        total.merge(part)
    return total


def test_paired_gain_interval_covers_the_true_gain_and_beats_independent_intervals():
    """Two observers of the same white-noise images: one sees 4 of 8 pixels, the other all 8.
    Their SNRs are 1 and 1.3 exactly, so the gain is 0.3. 1,000 trials of 400 + 400 images in
    20 blocks: the jackknife interval covers 0.3 in 95% of them within 4 standard errors of
    the trial count, and is narrower than the interval of independent SNR estimates."""
    rng = np.random.default_rng(2)
    delta = np.zeros(8)
    delta[:4] = 0.5  # SNR of the first four pixels: 1
    delta[4] = math.sqrt(1.3**2 - 1.0)  # all eight: 1.3
    trials, per_class, blocks, covered, paired, independent = 1000, 400, 20, 0, [], []
    for _ in range(trials):
        absent = rng.normal(size=(per_class, 8))
        present = rng.normal(size=(per_class, 8)) + delta
        estimates = {}
        for name, pixels in (("few", slice(0, 4)), ("all", slice(0, 8))):
            a_parts, p_parts = (
                _blocks(absent[:, pixels], blocks),
                _blocks(present[:, pixels], blocks),
            )
            a_total, p_total = _merged(a_parts), _merged(p_parts)
            full = _snr(a_total, p_total)
            outs = [
                _snr(unmerge_moments(a_total, a), unmerge_moments(p_total, b))
                for a, b in zip(a_parts, p_parts)
            ]
            estimates[name] = (full, np.asarray(outs))
        (few, few_out), (all_, all_out) = estimates["few"], estimates["all"]
        interval = jackknife_interval(all_ / few - 1, all_out / few_out - 1)
        covered += interval.low <= 0.3 <= interval.high
        paired.append(interval.high - interval.low)
        se_few = jackknife_interval(few, few_out).se / few
        se_all = jackknife_interval(all_, all_out).se / all_
        t = (interval.high - interval.low) / (2 * interval.se)
        independent.append(2 * t * (all_ / few) * math.hypot(se_few, se_all))
    coverage = covered / trials
    assert abs(coverage - 0.95) <= 4 * math.sqrt(0.95 * 0.05 / trials)
    assert np.mean(paired) < 0.9 * np.mean(independent)


def test_a_sweep_with_jackknife_blocks_reports_paired_gain_intervals(tmp_path):
    cfg = compose(["experiment=fig10", "size=8", "n_images=400", "batch_size=50",
                   "sweep.beta=[0.0,30.0]", "sweep.amplitude=[0.2]", "jackknife_blocks=8",
                   "progress=false", "tensorboard=false", "log_every=0"])  # fmt: skip
    result = run(cfg, output_dir=tmp_path)
    assert len(result.snr) == 2
    [row] = gains(load_runs(tmp_path))
    assert row["jackknife_blocks"] == 8
    assert row["gain_low_jackknife"] < row["gain"] < row["gain_high_jackknife"]
    assert 0 < row["jackknife_over_unpaired_width"]


def _stereo_gain_study(trials: int, seed: int = 3) -> dict[float, tuple[float, float]]:
    """Coverage of the true gain and width against independent jackknife intervals, per β,
    for linear stereo views (absorption α = 0.5, trilinear samples, so that 8³ views differ at
    10° already) of white noise, 600 + 600 images in 20 blocks; the truth SNR(β) =
    sqrt(ΔᵀK⁺Δ) from the Observer's analytic moments."""
    from torchstereo.observer import Observer
    from torchstereo.stats import snr_theoretical

    betas = (0.0, 10.0, 20.0, 30.0)
    base = [
        "size=8",
        "render=absorption",
        "render.alpha=0.5",
        "render.interpolation=trilinear",
        "render.samples_per_voxel=2",
        "signal.amplitude=0.25",
        "estimator=theoretical",
    ]
    observers = {b: Observer.from_config(compose([*base, f"render.beta={b}"])) for b in betas}
    truth = {b: snr_theoretical(o.delta(), o.covariance()).snr for b, o in observers.items()}
    generator = torch.Generator().manual_seed(seed)
    covered = {b: 0 for b in betas[1:]}
    ratios = {b: [] for b in betas[1:]}
    for _ in range(trials):
        volumes = {c: torch.randn(600, 8, 8, 8, generator=generator) for c in ("absent", "present")}
        estimates = {}
        for b, observer in observers.items():
            views = {
                c: observer.render(v, c)[:, : observer.accumulated_views]
                for c, v in volumes.items()
            }
            x = {c: v.reshape(600, -1).double().numpy() for c, v in views.items()}
            a_parts, p_parts = _blocks(x["absent"], 20), _blocks(x["present"], 20)
            a_total, p_total = _merged(a_parts), _merged(p_parts)
            outs = [_snr(unmerge_moments(a_total, a), unmerge_moments(p_total, q))
                    for a, q in zip(a_parts, p_parts)]  # fmt: skip
            estimates[b] = (_snr(a_total, p_total), np.asarray(outs))
        zero, zero_out = estimates[0.0]
        for b in betas[1:]:
            full, outs = estimates[b]
            paired = jackknife_interval(full / zero - 1, outs / zero_out - 1)
            covered[b] += paired.low <= truth[b] / truth[0.0] - 1 <= paired.high
            se = math.hypot(jackknife_interval(full, outs).se / full,
                            jackknife_interval(zero, zero_out).se / zero)  # fmt: skip
            ratios[b].append(paired.se / ((full / zero) * se))
    return {b: (covered[b] / trials, float(np.mean(ratios[b]))) for b in betas[1:]}


@pytest.mark.slow
def test_paired_gain_interval_at_the_paper_angles_on_linear_stereo_views():
    trials = 1000
    tolerance = 4 * math.sqrt(0.95 * 0.05 / trials)
    for beta, (coverage, width) in _stereo_gain_study(trials).items():
        assert abs(coverage - 0.95) <= tolerance, (beta, coverage)
        assert width < 1.0, (beta, width)  # narrower than independent intervals at every β

"""Figures a reader can read: labels that do not overprint, captions that say N and estimator."""

from __future__ import annotations

import itertools

import pytest

from torchstereo.bench.sve_plot import _label_k, _speed_figure
from torchstereo.config import compose


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _boxes(ax):
    renderer = ax.figure.canvas.get_renderer()
    return [t.get_window_extent(renderer) for t in ax.texts]


def test_k_labels_of_one_spot_merge_and_no_two_labels_overlap():
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 3))
    # one line whose k = 2, 4, 8 fall on one spot, and a second line crowding the first
    first = [(0.1, 1e4, 1), (0.035, 7e4, 2), (0.035, 7.05e4, 4), (0.0351, 7e4, 8)]
    second = [(0.1, 1.1e4, 1), (0.09, 1.2e4, 2), (0.095, 1.15e4, 4), (0.1, 1.05e4, 8)]
    points = [(x, y, k, "C0", 0) for x, y, k in first] + [(x, y, k, "C1", 1) for x, y, k in second]
    for line in (first, second):
        ax.plot([p[0] for p in line], [p[1] for p in line], "o-")
    ax.set_yscale("log")
    _label_k(ax, points)
    texts = [t.get_text() for t in ax.texts]
    assert "k=2,4,8" in texts
    labelled = sorted(int(k) for text in texts for k in text.removeprefix("k=").split(","))
    assert labelled == sorted(p[2] for p in points)  # every k once
    for a, b in itertools.combinations(_boxes(ax), 2):
        assert not a.overlaps(b)
    plt.close(fig)


def test_speed_figure_has_a_legend_in_every_panel():
    plt = _plt()
    rows = [
        dict(
            method=m, backend=b, interpolation=i, k=k, white_mean=0.01 * k + e, views_per_s=1e4 / k
        )
        for m in ("MIP", "abs α=1")
        for (b, i, e) in (("plan", "nearest", 0), ("grid_sample", "trilinear", 0.3))
        for k in (1, 2, 4)
    ]
    rows += [dict(method=m, backend="plan", interpolation="exact", k=None, white_mean=0.0,
                  views_per_s=3e4) for m in ("MIP", "abs α=1")]  # fmt: skip
    fig = _speed_figure(plt, rows, "1 thread", 24, 12.5)
    assert all(ax.get_legend() is not None for ax in fig.axes)
    # the title says what was measured, not a fixed size and angle
    assert "24³ → 24², β = 12.5°" in fig._suptitle.get_text()
    plt.close(fig)


def test_caption_and_display_label():
    from torchstereo.figures import _caption
    from torchstereo.report import Run, display_label

    def run(n, estimator):
        cfg = compose([f"n_images={n}", f"estimator={estimator}"])
        return Run(path=None, observer="Stereo_V", background="WhiteNoise", beta=0.0,
                   amplitude=0.05, n_images=n, method="mip", snr={}, timing={},
                   config=cfg)  # fmt: skip

    assert _caption([run(3000, "unknown_means")]) == "N = 3,000 per class, unknown-means estimator"
    both = _caption([run(1000, "unknown_means"), run(3000, "unknown_means"), run(5, "theoretical")])
    assert both == "N = 1,000–3,000 per class, unknown-means estimator + exact"
    ruled = run(3000, "unknown_means")
    ruled.snr["pinv"] = "structural"
    assert _caption([ruled]).endswith("unknown-means estimator, structural rank")
    assert display_label(compose(["display=quantize", "display.bits=3"]).display) == (
        "Quantize(bits=3, rounding=nearest)"
    )
    lcd = display_label(compose(["display=stereo_lcd"]).display)
    assert lcd.startswith("Quantize(bits=8") and "Crosstalk(left_to_right=0.02)" in lcd


@pytest.mark.parametrize("count", [1, 2, 5])
def test_dodge_spreads_series_symmetrically(count):
    from torchstereo.figures import _dodge

    offsets = [_dodge(i, count, 3.0) for i in range(count)]
    assert sum(offsets) == pytest.approx(0.0)
    assert max(offsets) - min(offsets) == pytest.approx(3.0 if count > 1 else 0.0)


def test_sweep_ticks_never_overprint_crowded_values():
    from torchstereo.figures import _linear_ticks

    assert _linear_ticks([0, 0.02, 0.05, 0.1, 0.2, 0.5]) == [0, 0.05, 0.1, 0.2, 0.5]
    assert _linear_ticks([4, 5, 6, 8, 10]) == [4, 5, 6, 8, 10]
    assert _linear_ticks([0, 0.49, 0.5]) == [0, 0.5]  # the largest replaces a close neighbour
    assert _linear_ticks([3.0]) == [3.0]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    values = [0, 0.02, 0.05, 0.1, 0.2, 0.5]
    ax.plot(values, values)
    ticks = _linear_ticks(values)
    ax.set_xticks(ticks, [f"{v:g}" for v in ticks])
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in ax.get_xticklabels() if t.get_text()]
    assert len(boxes) == len(ticks)
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])
    plt.close(fig)


def _given_run(tmp_path, name, overrides, shift, seed):
    """A Run on given images with synthetic test decision variables (a binormal pair)."""
    import numpy as np

    from torchstereo.report import Run
    from torchstereo.stats.roc import summarize_decisions

    cfg = compose(["experiment=user_images", "images.absent=/data/scan/absent.npy",
                   "images.present=/data/scan/present.npy", *overrides])  # fmt: skip
    rng = np.random.default_rng(seed)
    t_absent, t_present = rng.normal(0, 1, 200), rng.normal(shift, 1, 150)
    decision = {**summarize_decisions(t_absent, t_present).attrs(), "split": "holdout"}
    folder = tmp_path / f"experiment=user_images,images.absent=absent.npy,{name}"
    return Run(path=folder / "results.h5", observer="User_Images", background="UserImages",
               beta=0.0, amplitude=float("nan"), n_images=300, method="given",
               snr={"snr": shift, "auc_from_snr": 0.8, "pinv": "structural"}, timing={},
               config=cfg, data={"decision/t_absent": t_absent, "decision/t_present": t_present},
               decision=decision)  # fmt: skip


def test_roc_labels_name_the_keys_that_differ(tmp_path):
    from torchstereo.figures import roc_labels

    runs = [
        _given_run(tmp_path, "a", [], 1.0, 1),
        _given_run(tmp_path, "b", ["channels=laguerre_gauss"], 1.2, 2),
        _given_run(tmp_path, "c", ["seed=1"], 1.1, 3),
    ]
    labels = roc_labels(runs)
    # background.seed repeats seed (${seed}); the channels are named as the report names them
    assert labels == ["pixels, seed=0", "laguerre_gauss × 10, seed=0", "pixels, seed=1"]
    # configurations that agree are told apart by their folders
    same = roc_labels([_given_run(tmp_path, n, [], 1.0, i) for i, n in enumerate("xy")])
    assert len(set(same)) == 2
    assert all("images.absent=absent.npy," in label.replace("\n", " ") for label in same)


def test_roc_figure_keeps_its_legend_inside_the_axes_with_chance_last(tmp_path, monkeypatch):
    from torchstereo import figures

    plt = _plt()
    runs = [
        _given_run(tmp_path, "a", [], 1.0, 1),
        _given_run(tmp_path, "b", ["channels=laguerre_gauss"], 1.4, 2),
        _given_run(tmp_path, "c", ["seed=1", "images.test_fraction=0.3"], 1.2, 3),
    ]
    kept = {}
    monkeypatch.setattr(figures, "_save", lambda fig, path, **_: kept.setdefault("fig", fig))
    figures.plot_roc(runs, tmp_path)
    fig = kept["fig"]
    fig.tight_layout()
    fig.canvas.draw()
    (ax,) = fig.axes
    legend = ax.get_legend()
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts[-1] == "chance" and len(texts) == 4
    assert all("AUC " in t and "Φ(SNR/√2) 0.800" in t for t in texts[:-1])
    assert "images.test_fraction=0.3" in texts[2] and "laguerre_gauss × 10" in texts[1]
    assert not any("experiment=" in t for t in texts)  # no folder names
    renderer = fig.canvas.get_renderer()
    box, frame = legend.get_window_extent(renderer), ax.get_window_extent(renderer)
    assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 <= box.y1 <= frame.y1
    plt.close(fig)


def test_forest_plot_draws_each_pair_with_its_interval(tmp_path):
    import numpy as np

    from torchstereo.figures import forest_plot

    differences = {
        ("fbp", "ir"): {"delta": 0.031, "ci_low": 0.012, "ci_high": 0.050, "p_value": 0.0012},
        ("fbp", "dl"): {"delta": -0.012, "ci_low": -0.041, "ci_high": 0.017, "p_value": 0.41},
        ("ir", "dl"): {"delta": -0.043, "ci_low": -0.07, "ci_high": -0.016, "p_value": 2e-5},
    }
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 2.7))
    assert forest_plot(ax, differences) is ax
    fig.canvas.draw()
    ticks = {t.get_text(): t.get_position()[1] for t in ax.get_yticklabels()}
    assert ticks["fbp − ir"] > ticks["fbp − dl"] > ticks["ir − dl"]  # the first pair on top
    (bars,) = [c for c in ax.collections if len(c.get_segments()) == 3]
    ends = sorted((tuple(np.round(s[:, 0], 6)), s[0, 1]) for s in bars.get_segments())
    assert [e for e, _ in ends] == [(-0.07, -0.016), (-0.041, 0.017), (0.012, 0.05)]
    numbers = [t.get_text() for t in fig.axes[1].get_yticklabels()]
    assert "+0.031 [+0.012, +0.050], p = 0.001" in numbers
    assert "−0.043 [−0.070, −0.016], p < 0.001" in numbers
    assert ax.get_xlim()[0] < -0.07 and ax.get_xlim()[1] > 0.05  # every interval and zero shown
    plt.close(fig)
    path = forest_plot(tmp_path / "forest.png", differences, title="ΔAUC")
    assert path == tmp_path / "forest.png" and path.stat().st_size > 0
    with pytest.raises(ValueError, match="at least one pair"):
        forest_plot(tmp_path / "x.png", {})
    with pytest.raises(ValueError, match="lacks p_value"):
        forest_plot(tmp_path / "x.png", {("a", "b"): {"delta": 0, "ci_low": 0, "ci_high": 0}})
    bad = {("a", "b"): {"delta": 0.2, "ci_low": 0.0, "ci_high": 0.1, "p_value": 0.5}}
    with pytest.raises(ValueError, match="ci_low <= delta <= ci_high"):
        forest_plot(tmp_path / "x.png", bad)

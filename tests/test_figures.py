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

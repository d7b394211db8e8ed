"""The figures of ``speed-vs-error``: renderer speed against pixel error, and SNR and interval
width against the number of images and wall time."""

from __future__ import annotations

from pathlib import Path

import torch

#: (colour, marker) of each (backend, interpolation) in the speed-versus-error scatter.
STYLES = {
    ("plan", "exact"): ("k", "*"),
    ("plan", "nearest"): ("tab:blue", "o"),
    ("plan", "trilinear"): ("tab:orange", "o"),
    ("grid_sample", "nearest"): ("tab:blue", "s"),
    ("grid_sample", "trilinear"): ("tab:orange", "s"),
}


def plot(results: dict, folder: Path) -> list[Path]:
    """The speed-versus-error scatter and the convergence plot (those parts that ran), titled
    with the settings in ``results["setup"]``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    setup = results.get("setup", {})
    n = setup.get("threads", torch.get_num_threads())
    threads = f"{n} thread{'s' if n > 1 else ''}"
    written = []
    if "render" in results:
        fig = _speed_figure(plt, results["render"], threads, setup.get("size"), setup.get("beta"))
        written.append(_save(plt, fig, folder / "speed_vs_error.png"))
    if "convergence" in results:
        fig = _convergence_figure(plt, results["convergence"], threads)
        written.append(_save(plt, fig, folder / "speed_vs_error_convergence.png"))
    return written


def _save(plt, fig, path: Path) -> Path:
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _speed_figure(plt, rows: list[dict], threads: str, size: int | None, beta: float | None):
    """One panel per method: views/s against the mean pixel error on white noise, each panel
    with the legend of the variants it shows; the title gives the volume size and stereo
    angle the rows were measured at."""
    labels = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, len(labels), figsize=(4.6 * len(labels), 5.0), sharey=True)
    for ax, label in zip(axes, labels, strict=True):
        _speed_panel(ax, [r for r in rows if r["method"] == label])
        ax.set_title(label)
        # below the panel: inside, it would hide the slow variants' points
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                  title="backend, interpolation", title_fontsize=7)  # fmt: skip
    axes[0].set_ylabel(f"throughput (views/s, CPU, {threads})")
    where = [] if size is None else [f"{size}³ → {size}²"]
    where += [] if beta is None else [f"β = {beta:g}°"]
    fig.suptitle(
        f"Renderer speed versus pixel error{', ' if where else ''}{', '.join(where)} "
        "(k: samples per voxel)"
    )
    fig.tight_layout()
    return fig


def _speed_panel(ax, rows: list[dict]) -> None:
    """One method's variants, a line per (backend, interpolation), its points labelled by k
    (:func:`_label_k`)."""
    points = []
    for line, (key, (color, marker)) in enumerate(STYLES.items()):
        sel = [r for r in rows if (r["backend"], r["interpolation"]) == key]
        if not sel:
            continue
        ax.plot(
            [r["white_mean"] for r in sel],
            [r["views_per_s"] for r in sel],
            color=color,
            marker=marker,
            linestyle="-" if len(sel) > 1 else "",
            markersize=10 if key[1] == "exact" else 6,
            label=f"{key[0]}, {key[1]}",
        )
        points += [(r["white_mean"], r["views_per_s"], r["k"], color, line) for r in sel]
    ax.set_yscale("log")
    ax.set_xlabel("mean |pixel error| vs exact, white noise (data units)")
    ax.grid(True, which="both", alpha=0.3)
    _label_k(ax, points)


#: Where a k label may go, in points from its marker, tried in this order: beside the marker,
#: then farther above and below it.
LABEL_OFFSETS = tuple((dx, dy) for dy in (3, -10, 12, -19, 21, -28, 30, -37) for dx in (5, -5))


def _label_k(ax, points: list[tuple]) -> None:
    """Label the points ``(x, y, k, colour, line)`` of a panel with their k (``None``: a
    marker with no label, the exact traversal) without overprinting: the points of a line
    that fall on one spot (within 6 screen points) share one label (``k=2,4,8``), and each
    label takes the first offset of :data:`LABEL_OFFSETS` where its drawn box meets no label
    placed before and no marker."""
    ax.figure.canvas.draw()  # fixes the axis limits and the panel size
    renderer = ax.figure.canvas.get_renderer()
    to_points = 72 / ax.figure.dpi
    spots: list[tuple] = []
    for x, y, k, color, line in points:
        if k is None:
            continue
        px, py = ax.transData.transform((x, y)) * to_points
        for spot in spots:
            if spot[3] == line and abs(spot[0] - px) < 6 and abs(spot[1] - py) < 6:
                spot[2].append(k)
                break
        else:
            spots.append((px, py, [k], line, color, x, y))
    markers = [ax.transData.transform((x, y)) for x, y, *_ in points]
    taken: list = []
    for *_, ks, _, color, x, y in spots:
        text = f"k={','.join(str(k) for k in ks)}"
        for dx, dy in LABEL_OFFSETS:
            label = ax.annotate(
                text,
                (x, y),
                textcoords="offset points",
                xytext=(dx, dy),
                ha="left" if dx > 0 else "right",
                fontsize=7,
                color=color,
            )
            box = label.get_window_extent(renderer).padded(1)
            hits_marker = any(box.padded(2).contains(mx, my) for mx, my in markers)
            if not hits_marker and not any(box.overlaps(other) for other in taken):
                break
            if (dx, dy) != LABEL_OFFSETS[-1]:  # else: the last place, crowded or not
                label.remove()
        taken.append(box)


def _convergence_figure(plt, conv: dict, threads: str):
    """SNR / reference against N (left) and the relative error and interval width against the
    wall time of the streaming loop (right), one colour per observer."""
    import matplotlib.ticker

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for (name, res), color in zip(conv.items(), ("tab:blue", "tab:red"), strict=False):
        _convergence_curves(ax1, ax2, name, res, color)
        n_last = res["rows"][-1]["n"]
    ax1.axhline(1.0, color="k", lw=0.8)
    ax1.set_xscale("log")
    ax1.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:,.0f}"))
    ax1.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    # one tick per half decade: 20,000 and 30,000 side by side would overprint
    ax1.set_xticks([c for c in (1000, 3000, 10000, 30000, 100000) if c <= n_last])
    ax1.set_xlabel("images per class N")
    ax1.set_ylabel("SNR / reference (95% exact CI shaded)")
    ax1.legend(fontsize=8)
    ax2.set_xlabel(f"wall time of the streaming loop (s, CPU, {threads})")
    ax2.set_ylabel("fraction of the reference SNR")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
    observers = "; ".join(
        f"{name}: {str(res.get('estimator', '?')).replace('_', '-')} estimator, p = {res.get('p')}"
        for name, res in conv.items()
    )
    fig.suptitle(f"SNR and exact interval against images per class, white noise\n{observers}",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    return fig


def _convergence_curves(ax1, ax2, name: str, res: dict, color: str) -> None:
    rows, ref = res["rows"], res["reference"]
    n = [r["n"] for r in rows]
    ax1.fill_between(
        n,
        [r["ci_low"] / ref for r in rows],
        [r["ci_high"] / ref for r in rows],
        color=color,
        alpha=0.2,
    )
    ax1.plot(
        n,
        [r["snr"] / ref for r in rows],
        "o-",
        color=color,
        label=f"{name} (ref {'truth' if res['truth'] else 'N max'} = {ref:.3f})",
    )
    ax2.loglog(
        [r["wall_s"] for r in rows],
        [r["half_width_rel"] for r in rows],
        "o-",
        color=color,
        label=f"{name}, CI half-width",
    )
    # against its own last estimate, the last point of a reference run is 0 by definition
    scored = rows if res["truth"] is not None else rows[:-1]
    ax2.loglog(
        [r["wall_s"] for r in scored],
        [max(abs(r["error"]) / ref, 1e-5) for r in scored],
        "x--",
        color=color,
        label=f"{name}, |SNR − ref| / ref",
    )

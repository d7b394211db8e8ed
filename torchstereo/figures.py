"""The figures of ``python -m torchstereo.report``, one function each.

A figure function takes the runs (:class:`torchstereo.report.Run`) and the output folder, and
returns the path it wrote, or ``None`` when no run is of the kind it needs; :data:`FIGURES`
lists them in the order the report calls them, so a new figure is one function added there.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from torchstereo.config import PLATISA_DESIGNS, PLATISA_TWO_STAGE_DESIGNS, is_non_semantic
from torchstereo.runs import CHO_LABELS, Run, cho_design, flat_config
from torchstereo.volumes import display_to_data


def _figure(ncols: int, nrows: int = 1, size: float = 4.2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(size * ncols, size * nrows), squeeze=False)
    return fig, axes


def _caption(runs: list[Run], inches: float | None = None) -> str:
    """N per class, the estimator and its pseudo-inverse rule of ``runs``, for a title:
    "N = 30,000 per class, unknown-means estimator, structural rank" (a range or a list where
    they differ; "+ exact" where some are analytic values), wrapped into lines that fit a
    title ``inches`` wide at 9 points where given."""
    text = _caption_text(runs)
    if inches is None:
        return text
    width = max(20, int(12.5 * inches))
    lines: list[str] = []
    for part in text.split(", "):  # break between the caption's items where one is possible
        if lines and len(lines[-1]) + 2 + len(part) <= width:
            lines[-1] += f", {part}"
            continue
        if lines:
            lines[-1] += ","
        lines += textwrap.wrap(part, width) or [part]
    return "\n".join(lines)


def _caption_text(runs: list[Run]) -> str:
    sampled = [r for r in runs if r.config.estimator.name != "theoretical"]
    if not sampled:
        return "exact (theoretical) values"
    counts = sorted({r.n_images for r in sampled})
    estimators = sorted({str(r.config.estimator.name).replace("_", "-") for r in sampled})
    text = f"N = {counts[0]:,}" + (f"–{counts[-1]:,}" if len(counts) > 1 else "")
    text += f" per class, {', '.join(estimators)} estimator{'s' if len(estimators) > 1 else ''}"
    rules = sorted({str(r.snr["pinv"]) for r in sampled if r.snr.get("pinv")})
    if rules:  # the pseudo-inverse rule (docs/design.md, Notation and rank)
        text += f", {', '.join(rules)} rank"
    return text + (" + exact" if len(sampled) < len(runs) else "")


def _size_label(run: Run) -> str:
    """The volume size of a run: "32³", or "D×H×W" for a box."""
    size = run.config.get("size")
    if isinstance(size, int):
        return f"{size}³"
    return "×".join(str(int(v)) for v in size)


def _interval_label(runs: list[Run]) -> str:
    """The methods of the runs' intervals (``ci_method``): "exact", "influence", or both."""
    return " / ".join(sorted({str(r.snr.get("ci_method", "exact")) for r in runs}))


def _amplitude_label(amplitude: float) -> str:
    """a′ on the paper's 0–1 display scale with the same amplitude in data units (a = a′·255/32,
    docs/design.md, Units; white noise has σ = 1 data unit)."""
    return f"a′ = {amplitude:g} (a = {float(display_to_data(amplitude)):.3g})"


#: Legend title that says what the labels of :func:`_amplitude_label` are in.
AMPLITUDE_LEGEND = "a′: 0–1 display scale, a: data units"


def _dodge(index: int, count: int, spread: float) -> float:
    """Offset of series ``index`` of ``count`` so that their points spread over ``spread``
    around the true x (the points stay readable where the intervals overlap)."""
    return 0.0 if count < 2 else spread * (index / (count - 1) - 0.5)


def plot_snr_vs_beta(runs: list[Run], out: Path) -> Path | None:
    """SNR of Stereo_V against β per a′, one panel per background (paper Fig. 10). The series
    are dodged along β; a single angle gives points, not lines."""
    stereo = [r for r in runs if r.observer == "Stereo_V" and r.paper_setup]
    if not stereo:
        return None
    backgrounds = sorted({r.background for r in stereo})
    fig, axes = _figure(len(backgrounds), size=4.6)
    for ax, background in zip(axes[0], backgrounds):
        subset = [r for r in stereo if r.background == background]
        # runs of another N or volume size are series of their own
        series = sorted({(r.amplitude, r.n_images, _size_label(r)) for r in subset})
        betas = sorted({r.beta for r in subset})
        step = float(np.min(np.diff(betas))) if len(betas) > 1 else 1.0
        for i, (amplitude, count, size) in enumerate(series):
            points = sorted(
                (r for r in subset if (r.amplitude, r.n_images, _size_label(r)) == series[i]),
                key=lambda r: r.beta,
            )
            label = _amplitude_label(amplitude)
            if len({n for _, n, _ in series}) > 1:
                label += f", N = {count:,}"
            if len({z for _, _, z in series}) > 1:
                label += f", {size}"
            ax.errorbar(
                np.array([r.beta for r in points]) + _dodge(i, len(series), 0.3 * step),
                [r.snr["snr"] for r in points],
                yerr=_interval_bars(points),
                marker="o",
                markersize=4,
                capsize=2,
                linestyle="-" if len(points) > 1 else "none",
                label=label,
            )
        ax.set_xticks(betas)
        ax.set_title(f"Stereo_V (MIP), {background}\n{_caption(subset, 4.6)}", fontsize=9)
        ax.set_xlabel("stereo angle β (degrees)")
        ax.set_ylabel(f"SNR (unbiased, 95% {_interval_label(subset)} interval)")
        ax.grid(alpha=0.3)
        # below the panel: inside, it would hide points
        longest = max(len(text) for text in ax.get_legend_handles_labels()[1])
        ax.legend(fontsize=7, title=AMPLITUDE_LEGEND, title_fontsize=7, loc="upper center",
                  bbox_to_anchor=(0.5, -0.14), ncol=2 if longest <= 32 else 1)  # fmt: skip
    fig.set_size_inches(fig.get_size_inches()[0], 6.0)
    return _save(fig, out / "fig10_snr_vs_beta.png")


def plot_convergence(runs: list[Run], out: Path) -> Path | None:
    """Ideal2D_E against the number of images, beside Ideal2D_T (paper Fig. 6): the SNR with
    its interval (left), the error and the interval relative to Ideal2D_T in % (right)."""
    import matplotlib.ticker

    empirical = [r for r in runs if r.observer == "Ideal2D_E" and "convergence/n_images" in r.data]
    theory = {(r.background, r.amplitude): r for r in runs if r.observer == "Ideal2D_T"}
    if not empirical:
        return None
    fig, axes = _figure(2, size=4.6)
    counts_shown: set[int] = set()
    for run in empirical:
        counts = np.asarray(run.data["convergence/n_images"])
        counts_shown.update(int(n) for n in counts)
        snr = np.asarray(run.data["convergence/snr"])
        low, high = run.data["convergence/ci_low"], run.data["convergence/ci_high"]
        style = dict(marker="o", markersize=4, linestyle="-" if len(counts) > 1 else "none")
        label = f"Ideal2D_E, {run.background}, {_amplitude_label(run.amplitude)}"
        axes[0, 0].errorbar(counts, snr, yerr=[snr - low, high - snr], capsize=3, label=label,
                            **style)  # fmt: skip
        match = theory.get((run.background, run.amplitude))
        if match is not None:
            truth = match.snr["snr"]
            axes[0, 0].axhline(truth, color="k", ls="--", lw=1, label="Ideal2D_T (exact)")
            percent = [100 * (np.asarray(v) - truth) / truth for v in (snr, low, high)]
            line = axes[0, 1].plot(counts, percent[0], label=label, **style)[0]
            band = f"95% {_interval_label(empirical)} interval"
            axes[0, 1].fill_between(counts, percent[1], percent[2], color=line.get_color(),
                                    alpha=0.2, label=band)  # fmt: skip
    for ax in axes[0]:
        ax.set_xscale("log")
        ticks = _log_ticks(counts_shown)
        ax.set_xticks(ticks, [f"{n:,}" for n in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.tick_params(axis="x", labelrotation=30 if len(counts_shown) > 4 else 0)
        ax.set_xlabel("signal-absent images N (Δ known)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel(f"SNR (95% {_interval_label(empirical)} interval)")
    axes[0, 1].axhline(0, color="k", lw=1)
    axes[0, 1].set_ylabel("Ideal2D_E − Ideal2D_T (% of Ideal2D_T)")
    estimators = ", ".join(sorted({str(r.snr.get("estimator", "")) for r in empirical}))
    fig.suptitle(f"Ideal2D_E converging to Ideal2D_T\n{estimators.replace('_', '-')} estimator",
                 fontsize=9)  # fmt: skip
    return _save(fig, out / "fig6_convergence.png")


def plot_stereo2d(runs: list[Run], out: Path) -> Path | None:
    """Stereo_2D(β = 0) beside Ideal2D_T (paper Fig. 8), the exact values as dashed lines."""
    stereo = [r for r in runs if r.observer == "Stereo_2D"]
    theory = [r for r in runs if r.observer == "Ideal2D_T"]
    if not stereo or not theory:
        return None
    fig, axes = _figure(1, size=5.4)
    ax = axes[0, 0]
    entries = theory + stereo
    for x, run in enumerate(entries):
        ax.errorbar([x], [run.snr["snr"]], yerr=_interval_bars([run]), marker="o", capsize=4)
    for run in theory:
        ax.axhline(run.snr["snr"], color="k", ls="--", lw=0.8)
    labels = [
        f"{r.observer}\n{r.background}\n{_amplitude_label(r.amplitude)}\n"
        + ("exact" if r.config.estimator.name == "theoretical" else f"N = {r.n_images:,}")
        for r in entries
    ]
    ax.set_xticks(range(len(entries)), labels, fontsize=7)
    ax.set_xlim(-0.5, len(entries) - 0.5)
    ax.set_ylabel(f"SNR (95% {_interval_label(stereo)} interval)")
    ax.set_title(f"Stereo_2D(β = 0) against Ideal2D_T\n{_caption(stereo)}", fontsize=9)
    ax.grid(alpha=0.3)
    return _save(fig, out / "fig8_stereo2d_vs_ideal2d.png")


#: Half-width in pixels of the zoomed K′ window along dx, and its margin along dy.
KPRIME_ZOOM = (10, 3)


def plot_kprime(runs: list[Run], out: Path) -> Path | None:
    """K′ (Eq. 25–27) of Stereo_V per background and β (columns), paper Fig. 11.

    Axes are pixel offsets (dx, dy), zero at the centre; the right view sits below the left
    one, so the left–right covariance appears at dy = ±height. Each cell of K′ is drawn as a
    block of screen pixels (no interpolation). Under each map, a zoom on |dx| ≤ 10 and
    −3 ≤ dy ≤ height + 3 (K′ is point symmetric, so this half holds all of it) shows the
    single-pixel spots of white noise and their spreading with β at a readable size.
    """
    import matplotlib.pyplot as plt

    stereo = [r for r in runs if r.observer == "Stereo_V" and r.paper_setup and "kprime" in r.data]
    if not stereo:
        return None
    backgrounds = sorted({r.background for r in stereo})
    betas = sorted({r.beta for r in stereo})
    rows, cols = np.shape(stereo[0].data["kprime"])
    height = (rows + 1) // 4  # of one view: K′ of two stacked views has 4·height − 1 rows
    wide, margin = KPRIME_ZOOM
    full_h, zoom_h = 3.6, 0.06 * (height + 2 * margin + 1)
    fig, axes = plt.subplots(
        2 * len(backgrounds),
        len(betas),
        squeeze=False,
        figsize=(max(len(betas) * (3.6 * cols / rows + 1.6), 5.0),
                 len(backgrounds) * (full_h + zoom_h + 1.4) + 0.6),
        gridspec_kw={"height_ratios": [full_h, zoom_h] * len(backgrounds)},
        layout="constrained",
    )  # fmt: skip
    shown: list[Run] = []
    same_n = len({max(r.n_images for r in stereo if (r.background, r.beta) == key)
                  for key in {(r.background, r.beta) for r in stereo}}) == 1  # fmt: skip
    for i, background in enumerate(backgrounds):
        for j, beta in enumerate(betas):
            ax, zoom = axes[2 * i, j], axes[2 * i + 1, j]
            match = [r for r in stereo if r.background == background and r.beta == beta]
            if not match:
                ax.set_axis_off()
                zoom.set_axis_off()
                continue
            run = max(match, key=lambda r: r.n_images)  # of several, the most precise
            shown.append(run)
            kprime = np.asarray(run.data["kprime"])
            dy, dx = (kprime.shape[0] - 1) / 2, (kprime.shape[1] - 1) / 2
            for panel in (ax, zoom):
                image = panel.imshow(kprime, cmap="viridis", interpolation="nearest",
                                     extent=(-dx - 0.5, dx + 0.5, dy + 0.5, -dy - 0.5))  # fmt: skip
                panel.tick_params(labelsize=6)
                panel.set_xlabel("dx (pixels)", fontsize=7)
            bar = fig.colorbar(image, ax=[ax, zoom], fraction=0.08, pad=0.03)
            bar.set_label("K′ (data units²)", fontsize=7)
            bar.ax.tick_params(labelsize=6)
            zoom.set_xlim(-min(wide, dx) - 0.5, min(wide, dx) + 0.5)
            zoom.set_ylim(height + margin + 0.5, -margin - 0.5)
            zoom.set_title(f"zoom: dy = 0 … {height}", fontsize=7)
            title = f"{background}, β = {beta:g}°"
            ax.set_title(title if same_n else f"{title}\nN = {run.n_images:,}", fontsize=8)
            ax.set_ylabel(f"dy (pixels; ±{height}: left–right)", fontsize=7)
            zoom.set_ylabel("dy (pixels)", fontsize=7)
    fig.suptitle(f"Stationary covariance K′ of Stereo_V (MIP)\n{_caption(shown)}", fontsize=9)
    return _save(fig, out / "fig11_kprime.png", dpi=150, tight=False)


def plot_samples(runs: list[Run], out: Path) -> Path | None:
    """One signal-absent and one signal-present left/right pair per background and β (paper
    Fig. 5, 9), at the largest a′ of the runs; one grey scale per background (data units).
    """
    stereo = [
        r
        for r in runs
        if r.observer == "Stereo_V" and r.paper_setup and "samples/present" in r.data
    ]
    chosen: dict[tuple[str, float], Run] = {}
    for run in stereo:  # sorted by a′: the last one kept has the largest
        chosen[(run.background, run.beta)] = run
    if not chosen:
        return None
    backgrounds = sorted({b for b, _ in chosen})
    betas = sorted({beta for _, beta in chosen})
    rows = [(b, c) for b in backgrounds for c in ("absent", "present")]
    fig, axes = _figure(2 * len(betas), len(rows), size=1.7)
    fig.set_size_inches(1.6 * 2 * len(betas) + 1.2, 1.75 * len(rows) + 0.5)
    fig.set_layout_engine("constrained")
    for b, background in enumerate(backgrounds):
        runs_here = {beta: run for (name, beta), run in chosen.items() if name == background}
        shown = [run.data[f"samples/{kind}"][0] for run in runs_here.values()
                 for kind in ("absent", "present")]  # fmt: skip
        values = np.concatenate([np.ravel(pair) for pair in shown])
        low, high = np.percentile(values, [0.5, 99.5])
        image = None
        for c, kind in enumerate(("absent", "present")):
            i = 2 * b + c
            for j, beta in enumerate(betas):
                for v, eye in enumerate(("left", "right")):
                    ax = axes[i, 2 * j + v]
                    ax.set_xticks([])
                    ax.set_yticks([])
                    if beta not in runs_here:
                        ax.set_axis_off()
                        continue
                    pair = runs_here[beta].data[f"samples/{kind}"][0]
                    image = ax.imshow(pair[v], cmap="gray", vmin=low, vmax=high,
                                      interpolation="nearest")  # fmt: skip
                    if i == 0:
                        ax.set_title(f"β = {beta:g}°, {eye}", fontsize=8)
            label = f"{background}\nsignal {kind}"
            if kind == "present":
                label += f"\n{_amplitude_label(max(r.amplitude for r in runs_here.values()))}"
            axes[i, 0].set_ylabel(label, fontsize=7)
        if image is not None:
            bar = fig.colorbar(image, ax=list(axes[2 * b : 2 * b + 2].ravel()), fraction=0.02,
                               pad=0.01)  # fmt: skip
            bar.set_label("data units", fontsize=7)
            bar.ax.tick_params(labelsize=6)
    fig.suptitle("Stereo_V (MIP) sample images\none grey scale per background (0.5–99.5% of "
                 "its pixels)", fontsize=9)  # fmt: skip
    return _save(fig, out / "fig9_samples.png", tight=False)


def plot_displays(runs: list[Run], out: Path) -> Path | None:
    """Multi-view and perspective displays: the views of one signal-present sample of each
    multi-view run (top rows), and the SNR of every Stereo_V-type run with more than two
    cameras or perspective rays beside the two-view orthographic runs of the same root."""
    import matplotlib.pyplot as plt

    def cameras(run: Run) -> int:
        return int(run.config.render.get("n_cameras", 1))

    def projection(run: Run) -> str:
        return str(run.config.render.get("projection", "orthographic"))

    special = [
        r
        for r in runs
        if r.method != "volume" and (cameras(r) > 2 or projection(r) != "orthographic")
    ]
    if not special:
        return None
    setups = {(s.background, s.amplitude, s.n_images) for s in special}
    compared = [
        r
        for r in runs
        if r.method != "volume"
        and cameras(r) >= 2
        and r.config.get("channels") is None
        and str(r.config.display.get("_target_", "")).endswith(".Identity")
        and (r.background, r.amplitude, r.n_images) in setups
    ]
    multi = [r for r in special if cameras(r) > 2 and "samples/present" in r.data]
    columns = max([cameras(r) for r in multi], default=4)
    chart_height = 1.2 + 0.45 * len(compared)
    fig = plt.figure(figsize=(max(1.6 * columns + 1.0, 8.0), 1.8 * len(multi) + chart_height + 0.8),
                     layout="constrained")  # fmt: skip
    grid = fig.add_gridspec(len(multi) + 1, columns,
                            height_ratios=[1.8] * len(multi) + [chart_height])  # fmt: skip
    for row, run in enumerate(multi):
        views = run.data["samples/present"][0]
        angles = np.linspace(-run.beta / 2, run.beta / 2, len(views))
        low, high = np.percentile(views, [0.5, 99.5])
        axes = [fig.add_subplot(grid[row, v]) for v in range(len(views))]
        for ax, angle, view in zip(axes, angles, views):
            image = ax.imshow(view, cmap="gray", vmin=low, vmax=high, interpolation="nearest")
            ax.set_title(f"{angle:+.1f}°", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        axes[0].set_ylabel(f"{run.background}, signal present\n{_amplitude_label(run.amplitude)}",
                           fontsize=7)  # fmt: skip
        bar = fig.colorbar(image, ax=axes, fraction=0.02, pad=0.01)
        bar.set_label("data units", fontsize=7)
        bar.ax.tick_params(labelsize=6)
    ax = fig.add_subplot(grid[len(multi), :])
    compared.sort(key=lambda r: (r.background, cameras(r), projection(r), r.beta))
    labels = [
        f"{cameras(r)} views, β = {r.beta:g}°, {projection(r)}\n"
        f"{r.background}, {_amplitude_label(r.amplitude)}"
        for r in compared
    ]
    y = np.arange(len(compared))[::-1]  # the first one on top
    ax.errorbar([r.snr["snr"] for r in compared], y, xerr=_interval_bars(compared), fmt="o",
                capsize=3)  # fmt: skip
    ax.set_yticks(y, labels, fontsize=7)
    ax.set_ylim(-0.6, len(compared) - 0.4)
    ax.set_xlabel(f"SNR (95% {_interval_label(compared)} interval)")
    ax.set_title(_caption(compared), fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, out / "fig_displays.png", tight=False)


#: Axis labels of the configuration keys that sweeps usually vary (others: the key itself).
SWEEP_AXES = {
    "display.bits": "display bit depth (bits)",
    "display.left_to_right": "crosstalk, left into right (fraction of the other view)",
    "display.right_to_left": "crosstalk, right into left (fraction of the other view)",
    "display.std": "display noise σ (data units)",
    "render.beta": "stereo angle β (degrees)",
    "render.n_cameras": "views",
    "signal.amplitude": "signal amplitude a′ (0–1 display scale)",
    "channels.n_channels": "channels",
}


def plot_parameter_sweeps(runs: list[Run], out: Path) -> list[Path]:
    """SNR against the one numeric config key that varies within a group of runs.

    Runs are grouped by observer and by every config key except numeric ones; a group whose
    runs differ in exactly one numeric key (a display's crosstalk, bit depth, β, …) is a
    series of the figure ``fig_sweep_<observer>_<key>.png``, one series per group (labelled
    by its background: e.g. user volumes read from a file beside the same background
    generated). The paper's own figures are made above.
    """
    flats = [flat_config(run.config) for run in runs]
    groups: dict[tuple, list[tuple[Run, dict]]] = {}
    for run, flat in zip(runs, flats):
        fixed = tuple(
            sorted(
                (k, str(v))
                for k, v in flat.items()
                if not isinstance(v, (int, float)) or isinstance(v, bool)
            )
        )
        groups.setdefault((run.observer, fixed), []).append((run, flat))
    figures: dict[tuple[str, str], list[list[tuple[Run, dict]]]] = {}
    for (observer, _), members in groups.items():
        if len(members) < 2:
            continue
        keys = set(members[0][1])
        varying = [
            k
            for k in sorted(keys)
            if not is_non_semantic(k) and len({str(flat.get(k)) for _, flat in members}) > 1
        ]
        if len(varying) != 1 or (observer == "Stereo_V" and varying[0] == "render.beta"):
            continue
        key = varying[0]
        if key == "channels.n_train":  # plot_cho_training
            continue
        members.sort(key=lambda m: float(m[1][key]))
        figures.setdefault((observer, key), []).append(members)
    written = []
    for (observer, key), series in figures.items():
        fig, axes = _figure(1, size=5.2)
        ax = axes[0, 0]
        values = np.array([float(flat[key]) for members in series for _, flat in members])
        spread = 0.04 * (values.max() - values.min() or 1.0)
        for offset, members in enumerate(series):
            x = np.array([float(flat[key]) for _, flat in members])
            snr = np.array([run.snr["snr"] for run, _ in members])
            label = f"{members[0][0].background}, {members[0][0].n_images:,} images per class"
            ax.errorbar(x + _dodge(offset, len(series), spread), snr,
                        yerr=_interval_bars([r for r, _ in members]), marker="o", markersize=4,
                        capsize=3, label=label)  # fmt: skip
        swept = sorted(set(values.tolist()))
        labelled = _linear_ticks(swept)
        ax.set_xticks(labelled, [f"{v:g}" for v in labelled])
        ax.set_xticks(swept, minor=True)  # every swept value keeps a tick mark
        ax.set_xlabel(SWEEP_AXES.get(key, key))
        members = [run for m in series for run, _ in m]
        ax.set_ylabel(f"SNR (95% {_interval_label(members)} interval)")
        backgrounds = sorted({run.background for run in members})
        ax.set_title(f"{observer}, {', '.join(backgrounds)}\n{_caption(members, 5.2)}", fontsize=9)
        if len(series) > 1:
            ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        written.append(_save(fig, out / f"fig_sweep_{observer}_{key.replace('.', '_')}.png"))
    return written


def plot_cho_designs(runs: list[Run], out: Path) -> Path | None:
    """SNR of each Platiša CHO design, one panel per background (and display): sampled
    estimates with their exact 95% intervals, analytic values (``estimator=theoretical``) as
    open markers, one series per :func:`cho_design_series`."""
    panels = cho_design_series(runs)
    if not panels:
        return None
    fig, axes = _figure(len(panels), size=4.6)
    for ax, (panel, series) in zip(axes[0], sorted(panels.items())):
        for offset, (name, items) in enumerate(sorted(series.items(), key=_series_order)):
            items.sort(key=lambda item: PLATISA_DESIGNS.index(item[1]))
            x = np.array([PLATISA_DESIGNS.index(d) for _, d in items])
            x = x + _dodge(offset, len(series), min(0.6, 0.12 * (len(series) - 1)))
            snr = np.array([run.snr["snr"] for run, _ in items])
            if name == "exact":
                ax.plot(x, snr, "o", mfc="none", ms=9, label=name)
                continue
            ax.errorbar(x, snr, yerr=_interval_bars([r for r, _ in items]), fmt="s", capsize=3,
                        label=name)  # fmt: skip
        ax.set_xticks(range(len(PLATISA_DESIGNS)), [CHO_LABELS[d] for d in PLATISA_DESIGNS])
        members = [run for items in series.values() for run, _ in items]
        ax.set_ylabel(f"SNR (95% {_interval_label(members)} interval)")
        ax.set_title(f"Platiša CHO designs, {panel}\n{_caption(members, 4.6)}", fontsize=9)
        ax.grid(alpha=0.3)
        if len(series) > 2:  # below the panel: inside, a long legend hides points
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.08))
        else:
            ax.legend(fontsize=7)
    return _save(fig, out / "fig_cho_designs.png")


def cho_design_series(runs: list[Run]) -> dict[str, dict[str, list[tuple[Run, str]]]]:
    """The points of :func:`plot_cho_designs`: ``{panel: {series: [(run, design), …]}}``.

    A panel is a background (and display); a series is ``"exact"`` or an estimator with N
    per class. Where a series holds a two-stage design several times (a training-size sweep
    beside the design sweep, see :func:`plot_cho_training`), its two-stage points are split
    into one series per training size (``"…, templates from 2,000"``): every run is one
    point, and no two points of a series share a design.
    """
    panels: dict[str, dict[str, list[tuple[Run, str]]]] = {}
    for run in runs:
        design = cho_design(run)
        if design is None:
            continue
        display = str(run.config.display.get("_target_", "")).rsplit(".", 1)[-1]
        panel = run.background + ("" if display == "Identity" else f" + {display}")
        estimator = str(run.config.estimator.name)
        series = "exact" if estimator == "theoretical" else f"{estimator}, {run.n_images:,} images"
        panels.setdefault(panel, {}).setdefault(series, []).append((run, design))
    for panel in panels.values():
        for name, items in list(panel.items()):
            designs = [d for _, d in items]
            if len(set(designs)) == len(designs):
                continue
            panel[name] = [(r, d) for r, d in items if d not in PLATISA_TWO_STAGE_DESIGNS]
            for run, design in items:
                if design in PLATISA_TWO_STAGE_DESIGNS:
                    n_train = int(run.config.channels.n_train)
                    panel.setdefault(
                        f"{name}, templates from {n_train:,} training images", []
                    ).append((run, design))
            if not panel[name]:
                del panel[name]
    return panels


def _series_order(item: tuple[str, list]) -> tuple:
    """Series of the designs figure: exact values first, then by name with training sizes in
    numeric order (200 training images before 1,000)."""
    name = item[0]
    head, _, size = name.partition(", templates from ")
    count = size.split(" ", 1)[0].replace(",", "")
    return (name != "exact", head, int(count) if count else -1)


def plot_cho_training(runs: list[Run], out: Path) -> Path | None:
    """SNR of the two-stage designs (msCHO_a, msCHO_b) against the number of training images
    per class used to fit their slice templates, one line per design and background."""
    lines: dict[str, list[Run]] = {}
    for run in runs:
        design = cho_design(run)
        if design in PLATISA_TWO_STAGE_DESIGNS and run.config.estimator.name != "theoretical":
            label = f"{CHO_LABELS[design]}, {run.background}"
            lines.setdefault(label, []).append(run)
    lines = {k: v for k, v in lines.items() if len({r.config.channels.n_train for r in v}) > 1}
    if not lines:
        return None
    fig, axes = _figure(1)
    ax = axes[0, 0]
    counts: set[int] = set()
    for offset, (label, members) in enumerate(sorted(lines.items())):
        members.sort(key=lambda r: int(r.config.channels.n_train))
        x = np.array([int(r.config.channels.n_train) for r in members])
        counts.update(int(n) for n in x)
        snr = [r.snr["snr"] for r in members]
        shifted = x * 1.03 ** (offset - (len(lines) - 1) / 2)  # side by side on the log axis
        ax.errorbar(shifted, snr, yerr=_interval_bars(members), marker="o", capsize=3, label=label)
    ax.set_xscale("log")
    ticks = _log_ticks(counts)
    ax.set_xticks(ticks, [f"{n:,}" for n in ticks])
    ax.minorticks_off()
    ax.set_xlabel("training images per class (slice templates)")
    members = [run for runs_ in lines.values() for run in runs_]
    ax.set_ylabel(f"SNR (95% {_interval_label(members)} interval)")
    ax.set_title(f"Two-stage CHOs against training size\n{_caption(members, 4.2)}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "fig_cho_training.png")


def plot_roc(runs: list[Run], out: Path) -> Path | None:
    """Empirical ROC curves of the runs on given images (their test images' decision
    variables), one panel per split. Each legend entry names what tells the run apart from the
    others of its panel (:func:`roc_labels`), then its empirical AUC with its interval (DeLong
    or bootstrap, at the run's level) and Φ(SNR/√2) of the training estimate; the legend sits
    inside the axes, in the lower right (below the chance line, where a curve above chance
    does not go), with "chance" last."""
    from torchstereo.stats.roc import roc_axes, roc_curve

    tested = [run for run in runs if run.decision and "decision/t_absent" in run.data]
    if not tested:
        return None
    splits = sorted({str(run.decision.get("split", "")) for run in tested})
    # the legend stays inside the axes, below the curves: the more runs, the larger the axes
    most = max(sum(str(r.decision.get("split", "")) == s for r in tested) for s in splits)
    fig, axes = _figure(len(splits), size=5.2 + 0.45 * max(0, most - 2))
    for ax, split in zip(axes[0], splits):
        members = [run for run in tested if str(run.decision.get("split", "")) == split]
        for run, name in zip(members, roc_labels(members)):
            fpr, tpr, _ = roc_curve(run.data["decision/t_absent"], run.data["decision/t_present"])
            d = run.decision
            text = f"AUC {d['auc']:.3f} [{d['ci_low']:.3f}, {d['ci_high']:.3f}]"
            if "auc_from_snr" in run.snr:
                text += f", Φ(SNR/√2) {run.snr['auc_from_snr']:.3f}"
            ax.plot(fpr, tpr, linewidth=1.3, label=f"{name}\n{text}")
        roc_axes(ax)
        ax.grid(alpha=0.3)
        first = members[0].decision
        trained = _caption(members).replace(" per class, ", " per class,\n")
        ax.set_title(
            f"{split}: tested on {int(first['n_absent']):,} + {int(first['n_present']):,} "
            f"images\ntrained on {trained}",
            fontsize=9,
        )
        levels = sorted({f"{100 * float(r.decision.get('level', 0.95)):g}%" for r in members})
        methods = sorted({_interval_name(r.decision.get("interval", "delong")) for r in members})
        ax.legend(
            loc="lower right",
            fontsize=7,
            title=f"empirical AUC, {'/'.join(levels)} {'/'.join(methods)} interval",
            title_fontsize=7,
            framealpha=0.9,
        )
    return _save(fig, out / "roc.png")


def _interval_name(method) -> str:
    """An AUC interval's method (``/decision`` ``interval``) as a caption names it."""
    names = {"delong": "DeLong", "pairs-bound": "pairs-bound"}
    return names.get(str(method), str(method).replace("-", " "))


def roc_labels(members: list[Run], width: int = 44) -> list[str]:
    """What tells each of ``members`` apart: the configuration keys whose values differ
    between them (the bookkeeping keys left out), as ``key=value``; the observer by its name
    first; a run's channels as their label (``laguerre_gauss × 10``, or "pixels"); a path as
    its file name. Runs whose
    configurations agree are told apart by their folder. Wrapped at ``width`` characters."""
    from torchstereo.runs import channels_label, text

    flats = [flat_config(run.config) for run in members]
    keys = sorted({key for flat in flats for key in flat})
    differing = [
        key
        for key in keys
        if not is_non_semantic(key)
        and key.split(".", 1)[0] not in ("sweep", "hydra")
        and len({text(flat.get(key)) for flat in flats}) > 1
    ]
    # a key that only repeats another one's values (background.seed = ${seed}): the shorter
    # name is kept
    columns: dict[tuple, str] = {}
    for key in sorted(differing, key=lambda k: (len(k), k)):
        columns.setdefault(tuple(text(flat.get(key)) for flat in flats), key)
    differing = sorted(columns.values())
    channels = any(key.split(".", 1)[0] == "channels" for key in differing)
    named = "observer.name" in differing  # (the observer first, by its name)
    labels = []
    for run, flat in zip(members, flats):
        parts = [str(flat.get("observer.name"))] if named else []
        if channels:
            parts.append(channels_label(run) or "pixels")
        for key in differing:
            if key.split(".", 1)[0] != "channels" and key != "observer.name":
                parts.append(f"{key}={_short_value(flat.get(key))}")
        labels.append(", ".join(parts))
    if len(set(labels)) < len(labels):  # same configuration: the folders tell them apart
        labels = [
            ", ".join(filter(None, (label, _folder(run)))) for label, run in zip(labels, members)
        ]
    return [_wrap(label, width) for label in labels]


def _folder(run: Run) -> str:
    """A run's folder name, its overrides separated so that it wraps between them."""
    return run.path.parent.name.replace(",", ", ")


def _wrap(text: str, width: int) -> str:
    """``text`` in lines of at most ``width`` characters where it has spaces; words are never
    cut (a file name stays whole)."""
    return (
        "\n".join(textwrap.wrap(text, width, break_long_words=False, break_on_hyphens=False))
        or text
    )


def _short_value(value) -> str:
    """A configuration value for a label: a path as its file name, nothing as "none"."""
    if value is None:
        return "none"
    text = str(value)
    if "/" in text and not text.startswith("<"):
        return Path(text).name or text
    return text


def forest_plot(target, differences: dict, *, level: float = 0.95, title: str | None = None):
    """ΔAUC of paired comparisons, one row per pair, with its interval and p-value.

    ``target`` is a matplotlib ``Axes`` to draw on, or a path: the figure is then written
    there as a PNG and the path returned (the axes otherwise). ``differences`` maps a pair
    ``(a, b)`` of modality names to a dict with ``delta`` (AUC(a) − AUC(b)), ``ci_low``,
    ``ci_high`` (its interval at ``level``) and ``p_value`` (of ΔAUC = 0), as the paired
    comparison returns them. Each row shows the estimate and its interval against the dashed
    line of no difference, with the numbers on the right: ``0.031 [0.012, 0.050], p = 0.002``.
    The first pair is on top.
    """
    if not differences:
        raise ValueError("differences must hold at least one pair (a, b)")
    rows = []
    for pair, values in differences.items():
        if not (isinstance(pair, tuple) and len(pair) == 2):
            raise ValueError(f"differences keys must be pairs (a, b) of names; got {pair!r}")
        missing = [k for k in ("delta", "ci_low", "ci_high", "p_value") if k not in values]
        if missing:
            raise ValueError(f"differences[{pair!r}] lacks {', '.join(missing)}")
        delta, low, high, p = (float(values[k]) for k in ("delta", "ci_low", "ci_high", "p_value"))
        if not all(np.isfinite([delta, low, high])) or not low <= delta <= high:
            raise ValueError(
                f"differences[{pair!r}] needs finite ci_low <= delta <= ci_high; got "
                f"{low!r}, {delta!r}, {high!r}"
            )
        rows.append((f"{pair[0]} − {pair[1]}", delta, low, high, p))
    path = None
    if hasattr(target, "plot"):
        ax = target
    else:
        path = Path(target)
        fig, axes = _figure(1, size=1.0)
        fig.set_size_inches(6.4, 1.5 + 0.4 * len(rows))
        ax = axes[0, 0]
    y = np.arange(len(rows))[::-1]
    deltas = np.array([r[1] for r in rows])
    bars = np.array([[r[1] - r[2] for r in rows], [r[3] - r[1] for r in rows]])
    ax.errorbar(deltas, y, xerr=bars, fmt="s", color="C0", markersize=5, capsize=3)
    ax.axvline(0.0, color="0.4", linestyle="--", linewidth=0.8)
    ax.set_yticks(y, [r[0] for r in rows], fontsize=8)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    lows, highs = min(0.0, min(r[2] for r in rows)), max(0.0, max(r[3] for r in rows))
    margin = 0.08 * ((highs - lows) or 0.1)
    ax.set_xlim(lows - margin, highs + margin)
    ax.set_xlabel(f"ΔAUC (paired, {100 * level:g}% interval)")
    ax.grid(axis="x", alpha=0.3)
    numbers = ax.twinx()
    numbers.set_ylim(ax.get_ylim())
    texts = [f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}], {_p_text(p)}".replace("-", "−")
             for _, d, lo, hi, p in rows]  # fmt: skip
    numbers.set_yticks(y, texts, fontsize=8)
    numbers.tick_params(axis="y", length=0)
    numbers.text(1.02, 1.0, f"ΔAUC [{100 * level:g}% interval], p", transform=ax.transAxes,
                 fontsize=8, va="bottom", ha="left")  # fmt: skip
    if title:
        ax.set_title(title, fontsize=9)
    if path is None:
        return ax
    return _save(ax.figure, path)


def _p_text(p: float) -> str:
    """A p-value as a reader expects it: ``p = 0.012``, ``p < 0.001``."""
    if not np.isfinite(p):
        return "p = n/a"
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


def _linear_ticks(values: list[float], gap: float = 0.08) -> list[float]:
    """Swept values to label on a linear axis: the smallest, then each one at least ``gap`` of
    the range beyond the last kept, and the largest (in place of a kept one too close to it),
    so that crowded values (crosstalk 0, 0.02, 0.05) never overprint."""
    ordered = sorted(values)
    step = gap * ((ordered[-1] - ordered[0]) or 1.0)
    kept = [ordered[0]]
    for v in ordered[1:]:
        if v - kept[-1] >= step:
            kept.append(v)
    if kept[-1] != ordered[-1]:
        if len(kept) > 1:
            kept.pop()
        kept.append(ordered[-1])
    return kept


def _log_ticks(counts, ratio: float = 1.4) -> list[int]:
    """Image counts to label on a log axis: the largest, then each one at least ``ratio`` below
    the last kept, so that neighbouring labels (128,000 and 160,000) never overprint."""
    kept: list[int] = []
    for n in sorted(counts, reverse=True):
        if not kept or kept[-1] / n >= ratio:
            kept.append(n)
    return sorted(kept)


def _interval_bars(members: list[Run]) -> np.ndarray:
    """``yerr`` for matplotlib: distances from each SNR to its interval ends, ``(2, n)``."""
    return np.array(
        [[r.snr["snr"] - r.snr["ci_low"], r.snr["ci_high"] - r.snr["snr"]] for r in members]
    ).T


def _save(fig, path: Path, dpi: int = 120, tight: bool = True) -> Path:
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


#: The figures of the report, in the order written; each returns its path(s) or ``None``.
FIGURES = (
    plot_snr_vs_beta,
    plot_convergence,
    plot_stereo2d,
    plot_kprime,
    plot_samples,
    plot_cho_designs,
    plot_cho_training,
    plot_displays,
    plot_parameter_sweeps,
    plot_roc,
)

"""The figures of ``python -m torchstereo.report``, one function each.

A figure function takes the runs (:class:`torchstereo.report.Run`) and the output folder, and
returns the path it wrote, or ``None`` when no run is of the kind it needs; :data:`FIGURES`
lists them in the order the report calls them, so a new figure is one function added there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from torchstereo.config import NON_SEMANTIC_KEYS, PLATISA_DESIGNS, PLATISA_TWO_STAGE_DESIGNS
from torchstereo.report import CHO_LABELS, Run, _cho_design, _flat


def _figure(ncols: int, nrows: int = 1, size: float = 4.2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(size * ncols, size * nrows), squeeze=False)
    return fig, axes


def plot_snr_vs_beta(runs: list[Run], out: Path) -> Path | None:
    stereo = [r for r in runs if r.observer == "Stereo_V" and r.paper_setup]
    backgrounds = sorted({r.background for r in stereo})
    if not stereo:
        return None
    fig, axes = _figure(len(backgrounds))
    for ax, background in zip(axes[0], backgrounds):
        subset = [r for r in stereo if r.background == background]
        for amplitude in sorted({r.amplitude for r in subset}):
            points = sorted((r for r in subset if r.amplitude == amplitude), key=lambda r: r.beta)
            betas = [r.beta for r in points]
            snr = np.array([r.snr["snr"] for r in points])
            err = np.array(
                [[r.snr["snr"] - r.snr["ci_low"], r.snr["ci_high"] - r.snr["snr"]] for r in points]
            ).T
            ax.errorbar(betas, snr, yerr=err, marker="o", capsize=3, label=f"a′ = {amplitude:g}")
        ax.set_title(f"Stereo_V (MIP), {background}")
        ax.set_xlabel("stereo angle β (degrees)")
        ax.set_ylabel("SNR (unbiased, 95% exact interval)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, out / "fig10_snr_vs_beta.png")


def plot_convergence(runs: list[Run], out: Path) -> Path | None:
    empirical = [r for r in runs if r.observer == "Ideal2D_E" and "convergence/n_images" in r.data]
    theory = {(r.background, r.amplitude): r for r in runs if r.observer == "Ideal2D_T"}
    if not empirical:
        return None
    fig, axes = _figure(2)
    for run in empirical:
        counts = run.data["convergence/n_images"]
        snr = run.data["convergence/snr"]
        low, high = run.data["convergence/ci_low"], run.data["convergence/ci_high"]
        label = f"Ideal2D_E, {run.background}, a′ = {run.amplitude:g}"
        axes[0, 0].errorbar(
            counts, snr, yerr=[snr - low, high - snr], marker="o", capsize=3, label=label
        )
        match = theory.get((run.background, run.amplitude))
        if match is not None:
            truth = match.snr["snr"]
            axes[0, 0].axhline(truth, color="k", ls="--", lw=1, label="Ideal2D_T")
            axes[0, 1].plot(counts, 100 * (snr - truth) / truth, marker="o", label=label)
    axes[0, 0].set_xscale("log")
    axes[0, 0].set_xlabel("signal-absent images")
    axes[0, 0].set_ylabel("SNR")
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].set_xscale("log")
    axes[0, 1].axhline(0, color="k", lw=1)
    axes[0, 1].set_xlabel("signal-absent images")
    axes[0, 1].set_ylabel("Ideal2D_E − Ideal2D_T (% of Ideal2D_T)")
    for ax in axes[0]:
        ax.grid(alpha=0.3)
    return _save(fig, out / "fig6_convergence.png")


def plot_stereo2d(runs: list[Run], out: Path) -> Path | None:
    stereo = [r for r in runs if r.observer == "Stereo_2D"]
    theory = [r for r in runs if r.observer == "Ideal2D_T"]
    if not stereo or not theory:
        return None
    fig, axes = _figure(1)
    ax = axes[0, 0]
    entries = theory + stereo
    for x, run in enumerate(entries):
        err = [[run.snr["snr"] - run.snr["ci_low"]], [run.snr["ci_high"] - run.snr["snr"]]]
        ax.errorbar([x], [run.snr["snr"]], yerr=err, marker="o", capsize=4)
    ax.set_xticks(range(len(entries)))
    ax.set_xticklabels(
        [f"{r.observer}\n{r.background}, a′={r.amplitude:g}" for r in entries], fontsize=8
    )
    ax.set_ylabel("SNR (95% exact interval)")
    ax.set_title("Stereo_2D(β = 0) against Ideal2D_T")
    ax.grid(alpha=0.3)
    return _save(fig, out / "fig8_stereo2d_vs_ideal2d.png")


def plot_kprime(runs: list[Run], out: Path) -> Path | None:
    stereo = [r for r in runs if r.observer == "Stereo_V" and r.paper_setup and "kprime" in r.data]
    if not stereo:
        return None
    backgrounds = sorted({r.background for r in stereo})
    betas = sorted({r.beta for r in stereo})
    fig, axes = _figure(len(betas), len(backgrounds), size=3.2)
    for i, background in enumerate(backgrounds):
        for j, beta in enumerate(betas):
            ax = axes[i, j]
            match = [r for r in stereo if r.background == background and r.beta == beta]
            ax.set_axis_off()
            if match:
                image = ax.imshow(match[0].data["kprime"], cmap="viridis")
                fig.colorbar(image, ax=ax, fraction=0.046)
                ax.set_title(f"K′, {background}, β = {beta:g}°", fontsize=9)
    return _save(fig, out / "fig11_kprime.png")


def plot_samples(runs: list[Run], out: Path) -> Path | None:
    stereo = [
        r
        for r in runs
        if r.observer == "Stereo_V" and r.paper_setup and "samples/present" in r.data
    ]
    chosen = {}
    for run in stereo:
        chosen.setdefault((run.background, run.beta), run)
    if not chosen:
        return None
    fig, axes = _figure(2 * len(chosen), 1, size=2.6)
    for k, ((background, beta), run) in enumerate(sorted(chosen.items())):
        pair = run.data["samples/present"][0]
        for v, name in enumerate(("left", "right")):
            ax = axes[0, 2 * k + v]
            ax.imshow(pair[v], cmap="gray")
            ax.set_title(f"{background} β={beta:g}° {name}", fontsize=8)
            ax.set_axis_off()
    return _save(fig, out / "fig9_samples.png")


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
    compared = [
        r
        for r in runs
        if r.method != "volume"
        and cameras(r) >= 2
        and r.config.get("channels") is None
        and str(r.config.display.get("_target_", "")).endswith(".Identity")
        and r.background in {s.background for s in special}
    ]
    multi = [r for r in special if cameras(r) > 2 and "samples/present" in r.data]
    columns = max([cameras(r) for r in multi], default=4)
    fig = plt.figure(figsize=(1.6 * columns, 1.7 * len(multi) + 3.6))
    grid = fig.add_gridspec(len(multi) + 1, columns, height_ratios=[1] * len(multi) + [2.2])
    for row, run in enumerate(multi):
        views = run.data["samples/present"][0]
        angles = np.linspace(-run.beta / 2, run.beta / 2, len(views))
        for v, image in enumerate(views):
            ax = fig.add_subplot(grid[row, v])
            ax.imshow(image, cmap="gray")
            ax.set_title(f"{angles[v]:+.1f}°", fontsize=8)
            ax.set_axis_off()
    ax = fig.add_subplot(grid[len(multi), :])
    compared.sort(key=lambda r: (cameras(r), projection(r), r.beta))
    labels = [
        f"{cameras(r)} views, β={r.beta:g}°\n{projection(r)}, {r.background}" for r in compared
    ]
    x = np.arange(len(compared))
    ax.errorbar(x, [r.snr["snr"] for r in compared], yerr=_interval_bars(compared), fmt="o",
                capsize=3)  # fmt: skip
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("SNR (95% exact interval)")
    ax.grid(alpha=0.3)
    return _save(fig, out / "fig_displays.png")


def plot_parameter_sweeps(runs: list[Run], out: Path) -> list[Path]:
    """SNR against the one numeric config key that varies within a group of runs.

    Runs are grouped by observer and by every config key except numeric ones; a group whose
    runs differ in exactly one numeric key (a display's crosstalk, bit depth, β, …) is a
    series of the figure ``fig_sweep_<observer>_<key>.png``, one series per group (labelled
    by its background: e.g. user volumes read from a file beside the same background
    generated). The paper's own figures are made above.
    """
    flats = [_flat(run.config) for run in runs]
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
            if k not in NON_SEMANTIC_KEYS and len({str(flat.get(k)) for _, flat in members}) > 1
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
        fig, axes = _figure(1)
        ax = axes[0, 0]
        for offset, members in enumerate(series):
            x = np.array([float(flat[key]) for _, flat in members])
            if len(series) > 1:  # side by side, a little apart
                x = x + 0.01 * (offset - (len(series) - 1) / 2) * (x.max() - x.min() or 1.0)
            snr = np.array([run.snr["snr"] for run, _ in members])
            label = f"{members[0][0].background}, {members[0][0].n_images:,} images"
            ax.errorbar(x, snr, yerr=_interval_bars([r for r, _ in members]), marker="o",
                        capsize=3, label=label)  # fmt: skip
        ax.set_xlabel(key)
        ax.set_ylabel("SNR (95% exact interval)")
        backgrounds = sorted({members[0][0].background for members in series})
        ax.set_title(f"{observer}, {', '.join(backgrounds)}")
        if len(series) > 1:
            ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        written.append(_save(fig, out / f"fig_sweep_{observer}_{key.replace('.', '_')}.png"))
    return written


def plot_cho_designs(runs: list[Run], out: Path) -> Path | None:
    """SNR of each Platiša CHO design, one panel per background (and display): sampled
    estimates with their exact 95% intervals, analytic values (``estimator=theoretical``) as
    open markers. A series holding one design several times (a training-size sweep, see
    :func:`plot_cho_training`) is left out."""
    panels: dict[str, dict[str, list[tuple[Run, str]]]] = {}
    for run in runs:
        design = _cho_design(run)
        if design is None:
            continue
        display = str(run.config.display.get("_target_", "")).rsplit(".", 1)[-1]
        panel = run.background + ("" if display == "Identity" else f" + {display}")
        estimator = str(run.config.estimator.name)
        series = "exact" if estimator == "theoretical" else f"{estimator}, {run.n_images:,} images"
        panels.setdefault(panel, {}).setdefault(series, []).append((run, design))
    for panel in panels.values():
        for name in [n for n, items in panel.items() if len({d for _, d in items}) < len(items)]:
            del panel[name]
    panels = {name: series for name, series in panels.items() if series}
    if not panels:
        return None
    fig, axes = _figure(len(panels))
    for ax, (panel, series) in zip(axes[0], sorted(panels.items())):
        for offset, (name, items) in enumerate(sorted(series.items())):
            items.sort(key=lambda item: PLATISA_DESIGNS.index(item[1]))
            x = np.array([PLATISA_DESIGNS.index(d) for _, d in items]) + 0.12 * offset
            snr = np.array([run.snr["snr"] for run, _ in items])
            if name == "exact":
                ax.plot(x, snr, "o", mfc="none", ms=9, label=name)
                continue
            ax.errorbar(x, snr, yerr=_interval_bars([r for r, _ in items]), fmt="s", capsize=3,
                        label=name)  # fmt: skip
        ax.set_xticks(range(len(PLATISA_DESIGNS)), [CHO_LABELS[d] for d in PLATISA_DESIGNS])
        ax.set_ylabel("SNR (95% exact interval)")
        ax.set_title(panel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, out / "fig_cho_designs.png")


def plot_cho_training(runs: list[Run], out: Path) -> Path | None:
    """SNR of the two-stage designs (msCHO_a, msCHO_b) against the number of training images
    per class used to fit their slice templates, one line per design and background."""
    lines: dict[str, list[Run]] = {}
    for run in runs:
        design = _cho_design(run)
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
    ax.set_xticks(sorted(counts), [f"{n:,}" for n in sorted(counts)])
    ax.minorticks_off()
    ax.set_xlabel("training images per class (slice templates)")
    ax.set_ylabel("SNR (95% exact interval)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "fig_cho_training.png")


def _interval_bars(members: list[Run]) -> np.ndarray:
    """``yerr`` for matplotlib: distances from each SNR to its interval ends, ``(2, n)``."""
    return np.array(
        [[r.snr["snr"] - r.snr["ci_low"], r.snr["ci_high"] - r.snr["snr"]] for r in members]
    ).T


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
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
)

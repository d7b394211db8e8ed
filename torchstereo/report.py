"""``python -m torchstereo.report DIR``: tables and figures from every ``results.h5`` under DIR.

Writes into DIR:

- ``summary.csv``: one row per run (observer, background, β, a′, N, SNR and interval, rank, …);
- ``gain.csv``: Stereo_V gains SNR(β)/SNR(0) − 1 per background and amplitude, with an interval
  that treats the two runs as independent (delta method on the exact intervals' half-widths)
  and, for runs made with ``paired_blocks``, the paired interval from blocks of shared images
  next to the unpaired one from the same blocks (:func:`paired_gain`);
- ``fig10_snr_vs_beta.png``: SNR versus β per amplitude with interval bars (paper Fig. 10);
- ``fig6_convergence.png``: Ideal2D_E against Ideal2D_T versus the number of images (Fig. 6);
- ``fig8_stereo2d_vs_ideal2d.png``: Stereo_2D(β = 0) against Ideal2D_T (Fig. 8);
- ``fig11_kprime.png``: K′ maps per β and background (Fig. 11);
- ``fig9_samples.png``: sample left/right images of the Stereo_V runs (Fig. 5, 9);
- ``fig_cho_designs.png``: SNR of the Platiša et al. CHO designs (ssCHO, msCHO a/b/c, vCHO)
  per background, sampled estimates beside the exact values; ``fig_cho_training.png``: the
  two-stage designs against the number of images their slice templates were fitted on;
- ``fig_displays.png``: the views of multi-view runs and the SNR of multi-view and
  perspective displays beside two-view orthographic runs.

A figure is skipped, with a line saying so, when DIR holds no run of the kind it needs.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchstereo.config import NON_SEMANTIC_KEYS, PLATISA_DESIGNS, PLATISA_TWO_STAGE_DESIGNS
from torchstereo.volumes import data_to_display

Z95 = 1.959963984540054


@dataclass
class Run:
    """One results file, flattened into the fields the report groups by."""

    path: Path
    observer: str
    background: str
    beta: float
    amplitude: float  # a′ on the display scale
    n_images: int
    method: str
    snr: dict[str, Any]
    timing: dict[str, float]
    config: Any
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def paper_setup(self) -> bool:
        """The paper's setting: T = identity, no channels, two orthographic cameras."""
        cfg = self.config
        return (
            str(cfg.display.get("_target_", "")).endswith(".Identity")
            and cfg.get("channels") is None
            and int(cfg.render.get("n_cameras", 1)) in (1, 2)
            and cfg.render.get("projection", "orthographic") == "orthographic"
        )

    @property
    def se(self) -> float:
        """Standard error read off the exact interval's width (normal approximation)."""
        return (self.snr["ci_high"] - self.snr["ci_low"]) / (2 * Z95)


def load_runs(root: Path) -> list[Run]:
    """Every complete results file under ``root``, sorted by observer, background, β, a′.

    The template-training runs of two-stage CHOs (``<run>/train``) are not results; skipped.
    """
    from omegaconf import OmegaConf

    from torchstereo.io.results import read_results

    runs = []
    for path in sorted(root.rglob("results.h5")):
        try:
            stored = read_results(path)
        except (OSError, ValueError) as error:
            print(f"skipping {path}: {error}", file=sys.stderr)
            continue
        cfg = OmegaConf.create(stored["attrs"]["config"])
        if cfg.get("class_streams") is not None:  # a two-stage CHO's template training run
            continue
        amplitude = float(cfg.signal.amplitude)
        if cfg.signal.get("units", "display") == "data":
            amplitude = float(data_to_display(amplitude))
        runs.append(
            Run(
                path=path,
                observer=str(stored["attrs"]["observer"]),
                background=str(cfg.background._target_).rsplit(".", 1)[-1],
                beta=float(cfg.render.get("beta", 0.0)),
                amplitude=round(amplitude, 6),
                n_images=int(cfg.n_images),
                method=str(cfg.render.method),
                snr=stored["snr"],
                timing=stored["timing"],
                config=cfg,
                data={k: v for k, v in stored.items() if k not in ("attrs", "snr", "timing")},
            )
        )
    runs.sort(key=lambda r: (r.observer, r.background, r.amplitude, r.beta))
    return runs


SUMMARY_FIELDS = (
    "observer",
    "background",
    "method",
    "beta",
    "amplitude",
    "n_images",
    "snr",
    "ci_low",
    "ci_high",
    "snr_biased",
    "snr2_unbiased",
    "auc",
    "rank",
    "p",
    "estimator",
    "channels",
    "total_s",
    "path",
)


def write_summary(runs: list[Run], out: Path) -> Path:
    path = out / "summary.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        for run in runs:
            row = {key: run.snr.get(key) for key in SUMMARY_FIELDS if key in run.snr}
            row.update(
                observer=run.observer,
                background=run.background,
                method=run.method,
                beta=run.beta,
                amplitude=run.amplitude,
                n_images=run.n_images,
                channels=_channels_label(run),
                total_s=run.timing.get("total_s"),
                path=str(run.path.relative_to(out)),
            )
            writer.writerow(row)
    return path


def _channels_label(run: Run) -> str:
    """The channels of a channelized run ("" for none): a kind, or a Platiša design."""
    channels = run.config.get("channels")
    if channels is None:
        return ""
    design = _cho_design(run)
    if design is None:
        return f"{channels.kind} × {channels.n_channels}"
    label = CHO_LABELS[design].replace("$_", "_").replace("$", "")
    if design in PLATISA_TWO_STAGE_DESIGNS:
        label += f" (n_train={int(channels.n_train)})"
    return label


def gains(runs: list[Run]) -> list[dict[str, Any]]:
    """SNR(β)/SNR(0) − 1 for every Stereo_V run with a β = 0 partner (same background, a′)."""
    rows = []
    stereo = [r for r in runs if r.observer == "Stereo_V" and r.paper_setup]
    for run in stereo:
        if run.beta == 0:
            continue
        base = [
            r
            for r in stereo
            if r.beta == 0
            and r.background == run.background
            and r.amplitude == run.amplitude
            and r.n_images == run.n_images
        ]
        if not base:
            continue
        zero = base[0]
        ratio = run.snr["snr"] / zero.snr["snr"]
        rel = math.hypot(run.se / run.snr["snr"], zero.se / zero.snr["snr"])
        row = {
            "background": run.background,
            "amplitude": run.amplitude,
            "beta": run.beta,
            "snr_0": zero.snr["snr"],
            "snr_beta": run.snr["snr"],
            "gain": ratio - 1,
            "gain_low": ratio * (1 - Z95 * rel) - 1,
            "gain_high": ratio * (1 + Z95 * rel) - 1,
        }
        row.update(paired_gain(run, zero))
        row.update(jackknife_gain(run, zero))
        rows.append(row)
    return rows


def jackknife_gain(run: Run, zero: Run) -> dict[str, float]:
    """The delete-one-block jackknife interval of SNR(β)/SNR(0) − 1 (runs made with
    ``jackknife_blocks = G`` in one pass over shared images; torchstereo.stats.jackknife).

    Leave-out g estimates both angles on the same (G − 1)/G of the images, so the spread of
    the leave-out gains carries the covariance between the angles that independent intervals
    ignore; ``jackknife_over_unpaired_width`` compares it with the unpaired interval
    (``gain_low``/``gain_high``, from the two exact intervals).
    """
    from torchstereo.stats.jackknife import jackknife_interval

    pair = _shared_blocks(run, zero, "jackknife")
    if pair is None:
        return {}
    beta_out, zero_out = pair
    gain = run.snr["snr"] / zero.snr["snr"] - 1
    interval = jackknife_interval(gain, beta_out / zero_out - 1, level=0.95)
    unpaired = (
        (run.snr["snr"] / zero.snr["snr"])
        * Z95
        * math.hypot(run.se / run.snr["snr"], zero.se / zero.snr["snr"])
    )
    return {
        "jackknife_blocks": interval.n_blocks,
        "gain_low_jackknife": interval.low,
        "gain_high_jackknife": interval.high,
        "jackknife_over_unpaired_width": (interval.high - interval.low) / (2 * unpaired),
    }


def paired_gain(run: Run, zero: Run) -> dict[str, float]:
    """Intervals for SNR(β)/SNR(0) − 1 from paired blocks of images (batch means).

    With ``paired_blocks = G`` both runs were also estimated on G consecutive blocks of the
    same image indices (the same backgrounds at both angles). The block gains gᵢ vary less than
    independent runs would, because the backgrounds are shared; the full-data gain's standard
    error is sd(gᵢ)/√G, and the interval uses Student's t with G − 1 degrees of freedom. For
    comparison the same blocks give the unpaired standard error, which ignores the covariance
    between the two angles: ratio·sqrt(var(s_β)/s̄_β² + var(s_0)/s̄_0²)/√G.
    """
    from scipy import stats

    pair = _shared_blocks(run, zero, "blocks")
    if pair is None:
        return {}
    beta_blocks, zero_blocks = pair
    blocks = len(beta_blocks)
    quantile = stats.t.ppf(0.975, blocks - 1)
    ratio = run.snr["snr"] / zero.snr["snr"]
    paired_se = np.std(beta_blocks / zero_blocks - 1, ddof=1) / math.sqrt(blocks)
    unpaired_se = (
        ratio
        * math.hypot(
            np.std(beta_blocks, ddof=1) / beta_blocks.mean(),
            np.std(zero_blocks, ddof=1) / zero_blocks.mean(),
        )
        / math.sqrt(blocks)
    )
    return {
        "blocks": blocks,
        "gain_low_paired": ratio - 1 - quantile * paired_se,
        "gain_high_paired": ratio - 1 + quantile * paired_se,
        "gain_low_unpaired": ratio - 1 - quantile * unpaired_se,
        "gain_high_unpaired": ratio - 1 + quantile * unpaired_se,
        "paired_over_unpaired_width": paired_se / unpaired_se,
    }


def _shared_blocks(run: Run, zero: Run, group: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The per-block SNRs of ``group`` of two runs, when both were estimated on the same
    blocks of images (else ``None``)."""
    if f"{group}/snr" not in run.data or f"{group}/snr" not in zero.data:
        return None
    beta = np.asarray(run.data[f"{group}/snr"], dtype=float)
    base = np.asarray(zero.data[f"{group}/snr"], dtype=float)
    same = np.array_equal(run.data[f"{group}/n_images"], zero.data[f"{group}/n_images"])
    return (beta, base) if beta.shape == base.shape and same else None


def write_gains(rows: list[dict[str, Any]], out: Path) -> Path | None:
    if not rows:
        return None
    path = out / "gain.csv"
    fields = list(dict.fromkeys(key for row in rows for key in row))
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path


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


def _flat(config: Any) -> dict[str, Any]:
    from omegaconf import OmegaConf

    out: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        elif not isinstance(node, list):
            out[prefix[:-1]] = node

    walk(OmegaConf.to_container(config, resolve=True), "")
    return out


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


#: Figure label of each Platiša design (mathtext; summary.csv drops the ``$``).
CHO_LABELS = {
    "ss": "ssCHO",
    "msa": "msCHO$_a$",
    "msb": "msCHO$_b$",
    "msc": "msCHO$_c$",
    "v": "vCHO",
}


def _cho_design(run: Run) -> str | None:
    channels = run.config.get("channels")
    if channels is None or not str(channels.get("_target_", "")).endswith(".PlatisaSpec"):
        return None
    return str(channels.design)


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


def report(root: str | Path) -> list[Path]:
    """Write the tables and figures for every results file under ``root``; returns the paths."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"report folder {root} does not exist")
    runs = load_runs(root)
    if not runs:
        raise ValueError(f"no complete results.h5 under {root}")
    written = [write_summary(runs, root), write_gains(gains(runs), root)]
    plots = (
        plot_snr_vs_beta,
        plot_convergence,
        plot_stereo2d,
        plot_kprime,
        plot_samples,
        plot_cho_designs,
        plot_cho_training,
        plot_displays,
    )
    for plot in plots:
        path = plot(runs, root)
        if path is None:
            print(f"{plot.__name__}: no runs of that kind under {root}; skipped")
        written.append(path)
    written += plot_parameter_sweeps(runs, root)
    return [p for p in written if p is not None]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchstereo.report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("dir", help="a run or multirun folder")
    options = parser.parse_args(argv)
    try:
        paths = report(options.dir)
    except ValueError as error:
        print(f"torchstereo.report: {error}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

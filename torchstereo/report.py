"""``python -m torchstereo.report DIR [DIR ...] [--out OUT]``: tables and figures from every
``results.h5`` under the folders DIR, merged into one set.

Writes into OUT (default: the one DIR given; several need ``--out``):

- ``summary.csv``: one row per run: the setup (observer, background, renderer, cameras,
  projection, β, a′ on the display scale and in data units, display with its bit depth and
  crosstalk, channels, estimator, seed), N per class, SNR with its interval, ``auc_from_snr``
  = Φ(SNR/√2) with the interval it maps to, for given images the test images' empirical
  ``auc`` with its interval and their decision-variable SNR ``snr_test``, rank, time; then
  every configuration key that differs between the runs summarised (:func:`summary_rows`);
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
  perspective displays beside two-view orthographic runs;
- ``fig_sweep_<observer>_<key>.png``: SNR against the one numeric key a series of runs varies.

The figures are drawn by :mod:`torchstereo.figures`, one function each. A figure is skipped,
with a line saying so, when no run is of the kind it needs.

Only the attributes and the datasets the tables and figures use are read
(:data:`REPORT_DATASETS`), each size checked from the file's headers first; a results file that
is damaged, fails its checksum, declares absurd sizes or lacks ``/snr``, ``/timing`` or an
attribute the report needs (:data:`REPORT_REQUIRE`) is skipped with one line naming it and
what is wrong (torchstereo.io.results).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from torchstereo.config import is_non_semantic
from torchstereo.runs import (
    Z95,
    Run,
    channels_label,
    flat_config,
    load_runs,
    text,
)
from torchstereo.volumes import display_to_data

#: The columns of ``summary.csv`` every report has, in this order; after them come the
#: configuration keys that differ between the runs summarised (:func:`varying_keys`).
SUMMARY_FIELDS = (
    "observer",
    "background",
    "method",
    "n_cameras",
    "projection",
    "beta",
    "amplitude",
    "amplitude_data",
    "signal_units",
    "display",
    "display_bits",
    "crosstalk",
    "channels",
    "estimator",
    "pinv",
    "seed",
    "n_images",
    "n_absent",
    "n_present",
    "snr",
    "ci_low",
    "ci_high",
    "ci_method",
    "ci_exact_low",
    "ci_exact_high",
    "se_ratio",
    "kurtosis_absent",
    "kurtosis_present",
    "level",
    "auc_from_snr",
    "auc_from_snr_ci_low",
    "auc_from_snr_ci_high",
    "auc",
    "auc_ci_low",
    "auc_ci_high",
    "snr_test",
    "auc_from_snr_test",
    "split",
    "snr_biased",
    "snr2_unbiased",
    "rank",
    "p",
    "total_s",
    "path",
)

#: Configuration keys that a column of :data:`SUMMARY_FIELDS` already shows.
SHOWN_KEYS = (
    "observer.name",
    "background._target_",
    "render.method",
    "display._target_",
    "render.n_cameras",
    "render.projection",
    "render.beta",
    "signal.amplitude",
    "signal.units",
    "estimator.name",
    "seed",
    "n_images",
)


def varying_keys(runs: list[Run]) -> list[str]:
    """The flattened configuration keys whose values differ between ``runs`` (a key a run
    lacks or sets to null counts as empty), sorted. Left out: the bookkeeping keys, which do
    not change a result; the grid of a sweep (each point's own β and a′ are shown); the keys
    :data:`SUMMARY_FIELDS` already shows."""
    flats = [flat_config(run.config) for run in runs]
    keys = sorted({key for flat in flats for key in flat})
    return [
        key
        for key in keys
        if key not in SHOWN_KEYS
        and not is_non_semantic(key)
        and key.split(".", 1)[0] != "sweep"
        and len({text(flat.get(key)) for flat in flats}) > 1
    ]


def summary_rows(runs: list[Run], out: Path) -> list[dict[str, Any]]:
    """The rows of ``summary.csv``: :data:`SUMMARY_FIELDS`, then :func:`varying_keys`.

    ``amplitude`` is a′ on the paper's 0–1 display scale, ``amplitude_data`` the same amplitude
    in data units (a = a′·255/32; docs/design.md, Units), whatever ``signal_units`` the run's
    configuration used. ``auc_from_snr`` is Φ(SNR/√2) of the training estimate, its interval
    Φ at the ends of the SNR interval (the map is increasing). Runs on given images add the
    test images' empirical AUC (Mann–Whitney) ``auc`` with its interval ``auc_ci_low``,
    ``auc_ci_high``, their decision-variable SNR ``snr_test`` with ``auc_from_snr_test`` =
    Φ(snr_test/√2), and the split; for simulated runs, which have no test images, these are
    empty. Given images have no renderer: their ``n_cameras``, ``projection`` and ``beta`` are
    empty unless their configuration sets them, and the amplitude columns are empty where the
    signal has no amplitude. ``path`` is relative to ``out``.
    """
    from torchstereo.io.results import flat_decision
    from torchstereo.stats import auc_from_snr

    extra = varying_keys(runs)
    rows = []
    for run in runs:
        cfg, flat = run.config, flat_config(run.config)
        row = {key: run.snr.get(key) for key in SUMMARY_FIELDS if key in run.snr}
        row.pop("auc", None)  # only the empirical AUC of test images is named so
        for end in ("low", "high"):
            if f"auc_from_snr_ci_{end}" not in row and f"ci_{end}" in row:
                row[f"auc_from_snr_ci_{end}"] = float(auc_from_snr(float(row[f"ci_{end}"])))
        given = _given(run)
        cameras = _setting(run, "n_cameras", 1)
        amplitude = "amplitude" in cfg.signal or not given
        row.update(
            observer=run.observer,
            background=run.background,
            method=run.method,
            n_cameras=int(cameras) if cameras != "" else "",
            projection=str(_setting(run, "projection", "orthographic")),
            beta=run.beta if not given or "beta" in cfg.render else "",
            amplitude=run.amplitude if amplitude else "",
            amplitude_data=float(display_to_data(run.amplitude)) if amplitude else "",
            signal_units=str(cfg.signal.get("units", "display")) if amplitude else "",
            display=display_label(cfg.display),
            display_bits=_display_parameter(cfg.display, "bits"),
            crosstalk=_display_parameter(cfg.display, "left_to_right"),
            channels=channels_label(run),
            estimator=str(cfg.estimator.name),
            seed=int(cfg.seed),
            n_images=run.n_images,
            total_s=run.timing.get("total_s"),
            path=os.path.relpath(run.path, out),
        )
        if run.decision:
            row.update(flat_decision(run.decision))
            row["split"] = run.decision.get("split", "")
        row.update({key: flat.get(key, "") for key in extra})
        rows.append(row)
    return rows


def write_summary(runs: list[Run], out: Path) -> Path:
    rows = summary_rows(runs, out)
    path = out / "summary.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[*SUMMARY_FIELDS, *varying_keys(runs)])
        writer.writeheader()
        writer.writerows(rows)
    return path


def _given(run: Run) -> bool:
    """Whether the run is on given images (no renderer: the images are the views)."""
    return str(run.config.render.get("_target_", "")).endswith(".GivenViews")


def _setting(run: Run, key: str, default: Any) -> Any:
    """``render.<key>`` of a run, ``default`` where unset; for given images only what the
    configuration sets ("" otherwise: they were not rendered)."""
    return run.config.render.get(key, "" if _given(run) else default)


def _display_ops(display: Any) -> list[Any]:
    """The operators of a display, a ``Compose`` unpacked, in the order they act."""
    if str(display.get("_target_", "")).endswith(".Compose"):
        return [op for inner in display.ops for op in _display_ops(inner)]
    return [display]


def display_label(display: Any) -> str:
    """A display as its operators with their set parameters: ``Quantize(bits=3)``, …"""
    parts = []
    for op in _display_ops(display):
        name = str(op.get("_target_", "")).rsplit(".", 1)[-1]
        values = [
            f"{key}={value}"
            for key, value in op.items()
            if key != "_target_" and value is not None and not isinstance(value, (dict, list))
        ]
        parts.append(f"{name}({', '.join(values)})" if values else name)
    return " → ".join(parts)


def _display_parameter(display: Any, key: str) -> Any:
    """``key`` of the first display operator that has it ("" for none)."""
    for op in _display_ops(display):
        if op.get(key) is not None:
            return op.get(key)
    return ""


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
        row.update(influence_gain(run, zero))
        row.update(paired_gain(run, zero))
        row.update(jackknife_gain(run, zero))
        rows.append(row)
    return rows


def influence_gain(run: Run, zero: Run) -> dict[str, float]:
    """The paired interval of θ = SNR(β)/SNR(0) − 1 from the two runs' per-image influence
    values (``/influence``; docs/design.md, Paired gain intervals).

    Both points saw the same images (same seed and indices), so their estimates covary. On the
    log scale ``ln(θ + 1) = ln SNR_β − ln SNR_0`` has variance ``σ_β² + σ_0² − 2ρσ_βσ_0``, where
    σ = SE/SNR from each run's own (valid) interval and ρ is the correlation of the two
    estimates, ``Σ_c n_c·mean(φ_β φ_0) / sqrt(Σ_c n_c mean(φ_β²) · Σ_c n_c mean(φ_0²))`` over
    the sampled images φ of each class. The interval is ``(θ + 1)·exp(±z·sd) − 1``.
    """
    classes = [c for c in ("absent", "present") if f"influence/{c}" in run.data]
    if not classes or any(f"influence/{c}" not in zero.data for c in classes):
        return {}
    counts = {"absent": run.snr["n_absent"], "present": run.snr["n_present"]}
    if any(run.snr[f"n_{c}"] != zero.snr[f"n_{c}"] for c in ("absent", "present")):
        return {}
    beta_values = [np.asarray(run.data[f"influence/{c}"], dtype=float) for c in classes]
    zero_values = [np.asarray(zero.data[f"influence/{c}"], dtype=float) for c in classes]
    if any(a.shape != b.shape for a, b in zip(beta_values, zero_values)):
        return {}
    if not (run.snr["snr"] > 0 and zero.snr["snr"] > 0):
        return {}
    from torchstereo.stats import influence_correlation

    rho = influence_correlation(beta_values, zero_values, [counts[c] for c in classes])
    sigma_beta, sigma_zero = run.se / run.snr["snr"], zero.se / zero.snr["snr"]
    sd = math.sqrt(max(sigma_beta**2 + sigma_zero**2 - 2 * rho * sigma_beta * sigma_zero, 0.0))
    ratio = run.snr["snr"] / zero.snr["snr"]
    method = run.snr.get("ci_method", "exact")
    return {
        f"gain_low_{method}_paired": ratio * math.exp(-Z95 * sd) - 1,
        f"gain_high_{method}_paired": ratio * math.exp(Z95 * sd) - 1,
        "paired_correlation": rho,
    }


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


def report(roots: str | Path | list[str | Path], out: str | Path | None = None) -> list[Path]:
    """Write one set of tables and figures for every results file under ``roots`` into ``out``
    (default: the one folder given); returns the paths written."""
    roots = [Path(r) for r in ([roots] if isinstance(roots, (str, Path)) else roots)]
    if not roots:
        raise ValueError("report needs at least one folder")
    for root in roots:
        if not root.is_dir():
            raise ValueError(f"report folder {root} does not exist")
    if out is None:
        if len(roots) > 1:
            raise ValueError(f"--out is needed to merge {len(roots)} folders")
        out = roots[0]
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    runs = load_runs(roots)
    if not runs:
        raise ValueError(f"no complete, usable results.h5 under {', '.join(map(str, roots))}")
    out.mkdir(parents=True, exist_ok=True)
    from torchstereo.figures import FIGURES

    written = [write_summary(runs, out), write_gains(gains(runs), out)]
    for plot in FIGURES:
        paths = plot(runs, out)
        if not paths:
            print(f"{plot.__name__}: no runs of that kind; skipped")
        written += paths if isinstance(paths, list) else [paths]
    return [p for p in written if p is not None]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchstereo.report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("dirs", nargs="+", metavar="DIR", help="run or multirun folders")
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for the tables and figures (default: DIR)"
    )
    options = parser.parse_args(argv)
    try:
        paths = report(options.dirs, options.out)
    except ValueError as error:
        print(f"torchstereo.report: {error}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

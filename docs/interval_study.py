"""Replicate studies of the SNR intervals (docs/RESULTS.md, "Intervals that cover").

Each command prints one JSON line per seed (or one line for a truth); ``table`` turns the lines
into the rows of docs/RESULTS.md.

    python docs/interval_study.py replicates lumpy 4000 2000 2100 > lumpy_4000.jsonl
    python docs/interval_study.py given lumpy 4000 2000 2100 > given.jsonl   # via observe()
    python docs/interval_study.py truth lumpy 1000000 998 [--beta 0]
    python docs/interval_study.py runs lumpy 3000 3080 [--size 16] [--n-images 4000] > cli.jsonl
    python docs/interval_study.py gains 4000 4000 4100 [--background white] > gains.jsonl
    python docs/interval_study.py table TRUTH lumpy_4000.jsonl ...
    python docs/interval_study.py gain-table TRUTH_BETA TRUTH_ZERO gains.jsonl

``replicates`` makes the calls a run makes (Observer → CovarianceAccumulator →
snr_unknown_means → with_interval on the first min(4000, n) readout vectors of each class) for
Stereo_V at 16³, β = 30°, a′ = 0.07; ``runs`` goes through ``torchstereo.run`` itself (the
command line's path), ``gains`` through a two-point grid (β = 0 and 30°, a′ = 0.07, on the
same images) and the report's gain.csv rows.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import tempfile
from pathlib import Path

import numpy as np
import torch


def _observer(background: str, size: int, beta: float | None = None):
    from torchstereo import compose
    from torchstereo.observer import Observer

    overrides = [f"experiment=stereo_v_{background}", f"size={size}"]
    if beta is not None:
        overrides.append(f"render.beta={beta}")
    return Observer.from_config(compose(overrides))


def replicates(args) -> None:
    from torchstereo.stats import CovarianceAccumulator, snr_unknown_means, with_interval

    observer = _observer(args.background, args.size)
    keep = min(4000, args.n)
    for seed in range(args.first, args.last):
        moments, sample = {}, {}
        for cls in ("absent", "present"):
            acc = CovarianceAccumulator(observer.p_accumulated)
            for start in range(0, args.n, 4000):
                x = observer(torch.arange(start, min(start + 4000, args.n)), seed=seed, cls=cls)
                acc.update(x)
                if start == 0:
                    sample[cls] = x[:keep].double()
            moments[cls] = acc
        exact = snr_unknown_means(moments["absent"], moments["present"])
        r = with_interval(exact, moments["absent"], moments["present"],
                          sample["absent"], sample["present"])  # fmt: skip
        print(json.dumps({
            "seed": seed, "snr": r.snr, "lo": r.ci_low, "hi": r.ci_high, "elo": r.ci_exact_low,
            "ehi": r.ci_exact_high, "q": r.se_ratio, "ka": r.kurtosis_absent,
            "kp": r.kurtosis_present,
        }), flush=True)  # fmt: skip


def given(args) -> None:
    """The same simulated views handed to ``torchstereo.observe`` as the user's stereo pairs
    (``layout="views"``; resubstitution, so that it trains on every image)."""
    import torchstereo

    observer = _observer(args.background, args.size)
    views = observer.views
    for seed in range(args.first, args.last):
        stacks = []
        for cls in ("absent", "present"):
            x = observer(torch.arange(args.n), seed=seed, cls=cls).numpy()
            stacks.append(x.reshape(args.n, views, *observer.image_shape))
        r = torchstereo.observe(*stacks, layout="views", split="resubstitution")
        snr = r.snr
        print(json.dumps({
            "seed": seed, "snr": snr["snr"], "lo": snr["ci_low"], "hi": snr["ci_high"],
            "elo": snr["ci_exact_low"], "ehi": snr["ci_exact_high"], "q": snr["se_ratio"],
            "ka": snr["kurtosis_absent"], "kp": snr["kurtosis_present"],
        }), flush=True)  # fmt: skip


def truth(args) -> None:
    from torchstereo.stats import CovarianceAccumulator, snr_unknown_means

    observer = _observer(args.background, args.size, args.beta)
    moments = {}
    for cls in ("absent", "present"):
        acc = CovarianceAccumulator(observer.p_accumulated)
        for start in range(0, args.n, 5000):
            acc.update(observer(torch.arange(start, start + 5000), seed=args.seed, cls=cls))
        moments[cls] = acc
    r = snr_unknown_means(moments["absent"], moments["present"])
    found = {"snr": r.snr, "elo": r.ci_low, "ehi": r.ci_high}
    print(
        json.dumps(
            {"background": args.background, "n": args.n, "seed": args.seed, "beta": args.beta}
            | found
        )
    )


def runs(args) -> None:
    from torchstereo import compose, run

    keys = ("snr", "ci_low", "ci_high", "ci_exact_low", "ci_exact_high", "se_ratio", "ci_method")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first, args.last):
            cfg = compose([
                f"experiment=stereo_v_{args.background}", f"size={args.size}",
                f"n_images={args.n_images}", f"seed={seed}", "progress=false",
                "tensorboard=false",
            ])  # fmt: skip
            result = run(cfg, output_dir=Path(tmp) / str(seed))
            print(json.dumps({key: result.snr[key] for key in keys} | {"seed": seed}), flush=True)


def gains(args) -> None:
    from torchstereo import compose, run
    from torchstereo.report import gains as gain_rows
    from torchstereo.report import load_runs

    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first, args.last):
            out = Path(tmp) / str(seed)
            cfg = compose([
                "experiment=fig10", f"background={args.background}", f"size={args.size}",
                f"n_images={args.n}",
                f"seed={seed}", "sweep.beta=[0,30]", "sweep.amplitude=[0.07]", "progress=false",
                "tensorboard=false",
            ])  # fmt: skip
            run(cfg, output_dir=out)
            (row,) = gain_rows(load_runs(out))
            numbers = {k: float(v) for k, v in row.items() if isinstance(v, int | float)}
            print(json.dumps(numbers | {"seed": seed}), flush=True)


def _coverage(rows, truth, low, high):
    hits = np.mean([r[low] <= truth <= r[high] for r in rows])
    return hits, math.sqrt(hits * (1 - hits) / len(rows))


def table(args) -> None:
    """``| file | seeds | default coverage ± SE | width/(3.92·SD) | exact coverage ± SE |
    width | mean q | kurtosis absent/present | bias ± SE | default half-width |``"""
    for path in args.files:
        rows = [json.loads(line) for line in open(path)]
        snr = np.array([r["snr"] for r in rows])
        sd, t = snr.std(ddof=1), args.truth
        parts = [Path(path).stem, str(len(rows))]
        for low, high in (("lo", "hi"), ("elo", "ehi")):
            hits, se = _coverage(rows, t, low, high)
            width = np.mean([r[high] - r[low] for r in rows]) / (3.92 * sd)
            parts += [f"{hits:.2f} ± {se:.2f}", f"{width:.2f}"]
        parts.append(f"{np.mean([r['q'] for r in rows]):.2f}")
        kurtosis = [np.mean([r[key] for r in rows]) for key in ("ka", "kp")]
        parts.append(f"{kurtosis[0]:.2f} / {kurtosis[1]:.2f}")
        bias, bias_se = snr.mean() / t - 1, sd / math.sqrt(len(rows)) / t
        parts.append(f"{100 * bias:+.2f}% ± {100 * bias_se:.2f}%")
        half = np.mean([(r["hi"] - r["lo"]) / 2 for r in rows]) / t
        parts.append(f"{100 * half:.2f}%")
        print("| " + " | ".join(parts) + " |")


def gain_table(args) -> None:
    truth = args.truth_beta / args.truth_zero - 1
    rows = [json.loads(line) for line in open(args.file)]
    spread = 3.92 * np.std([r["gain"] for r in rows], ddof=1)
    for name, low, high in (
        ("paired (influence)", "gain_low_influence_paired", "gain_high_influence_paired"),
        ("unpaired (valid SEs)", "gain_low", "gain_high"),
    ):
        hits, se = _coverage(rows, truth, low, high)
        width = np.mean([r[high] - r[low] for r in rows]) / spread
        print(f"| {name} | {len(rows)} | {hits:.2f} ± {se:.2f} | {width:.2f} |")
    print(f"truth {truth:.4f}, mean ρ {np.mean([r['paired_correlation'] for r in rows]):.2f}")


def _seed_range(parser, *, n: bool) -> None:
    """``[n] first last [--size]``: images per class, the seeds first … last − 1, volume edge."""
    if n:
        parser.add_argument("n", type=int)
    parser.add_argument("first", type=int)
    parser.add_argument("last", type=int)
    parser.add_argument("--size", type=int, default=16)


def main() -> None:
    logging.getLogger("torchstereo").setLevel(logging.ERROR)
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(prog="python docs/interval_study.py")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("replicates", "given"):  # the same simulated views, two paths
        p = sub.add_parser(name)
        p.add_argument("background")
        _seed_range(p, n=True)
    p = sub.add_parser("truth")
    p.add_argument("background")
    p.add_argument("n", type=int)
    p.add_argument("seed", type=int)
    p.add_argument("--beta", type=float, default=None)
    p.add_argument("--size", type=int, default=16)
    p = sub.add_parser("runs")
    p.add_argument("background")
    _seed_range(p, n=False)
    p.add_argument("--n-images", type=int, default=4000)
    p = sub.add_parser("gains")
    p.add_argument("--background", default="lumpy")
    _seed_range(p, n=True)
    p = sub.add_parser("table")
    p.add_argument("truth", type=float)
    p.add_argument("files", nargs="+")
    p = sub.add_parser("gain-table")
    p.add_argument("truth_beta", type=float)
    p.add_argument("truth_zero", type=float)
    p.add_argument("file")
    args = parser.parse_args()
    commands = {"replicates": replicates, "given": given, "truth": truth, "runs": runs,
                "gains": gains, "table": table, "gain-table": gain_table}  # fmt: skip
    commands[args.command](args)


if __name__ == "__main__":
    main()

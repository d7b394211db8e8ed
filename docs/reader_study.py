"""Coverage of the reader-study intervals of observe() and compare(), by simulation.

    python docs/reader_study.py splits [--datasets 200] [--splits 10]
    python docs/reader_study.py paired [--datasets 400]

White Gaussian images (σ = 1 per pixel) with a flat signal s of amplitude a, so that every
truth is exact or a cheap NumPy simulation:

- ``splits``: ``observe(absent, present, n_splits=K)`` on N + N images, half of each class
  held out per split. The estimand of the mean test AUC (and test SNR) is the expected
  performance of a template trained on N/2 + N/2 images of the population: for a template w,
  AUC(w) = Φ(wᵀs / √(2 wᵀw)) and d′(w) = wᵀs / √(wᵀw) exactly, averaged here over 20,000
  independent training sets with NumPy's Hotelling template. The estimand of the mean training
  SNR is the population SNR |s|. Printed: the coverage of the corrected resampled t interval
  (``r.study[...]``) and, beside it, of the naive t interval (S²/K) it replaces.
- ``paired``: ``compare`` of two modalities that share each case's latent image and add their
  own noise; per replicate the truth of ΔAUC is exact for the two trained templates, and of
  ΔSNR from the two population SNRs (tests/test_compare.py runs a smaller version).
"""

from __future__ import annotations

import argparse
import logging
import math

import numpy as np
from scipy import special, stats


def phi(x):
    return 0.5 * special.erfc(-np.asarray(x) / math.sqrt(2))


def trained_truth(p: int, amplitude: float, n_train: int, draws: int, seed: int) -> dict:
    """E[AUC(w)] and E[d′(w)] of the Hotelling template trained on n_train + n_train white
    images of p pixels (NumPy, independent of the code under test)."""
    rng = np.random.default_rng(seed)
    s = np.full(p, amplitude)
    aucs, dprimes = [], []
    for _ in range(draws):
        x = rng.normal(size=(n_train, p))
        y = rng.normal(size=(n_train, p)) + s
        pooled = (x - x.mean(0)).T @ (x - x.mean(0)) + (y - y.mean(0)).T @ (y - y.mean(0))
        w = np.linalg.solve(pooled / (2 * n_train - 2), y.mean(0) - x.mean(0))
        dprime = w @ s / math.sqrt(w @ w)
        dprimes.append(dprime)
        aucs.append(phi(dprime / math.sqrt(2)))
    return {"auc": float(np.mean(aucs)), "snr_test": float(np.mean(dprimes)),
            "snr": float(math.sqrt(s @ s))}  # fmt: skip


def splits(datasets: int, k: int, n: int = 200, side: int = 3, amplitude: float = 0.15) -> None:
    from torchstereo import observe

    p = side * side
    truth = trained_truth(p, amplitude, n // 2, 20_000, seed=1)
    rng = np.random.default_rng(2)
    covered = {name: [0, 0] for name in truth}
    for _ in range(datasets):
        absent = rng.normal(size=(n, side, side))
        present = rng.normal(size=(n, side, side)) + amplitude
        study = observe(absent, present, n_splits=k).study
        for name, value in truth.items():
            row = study[name]
            covered[name][0] += row["ci_low"] <= value <= row["ci_high"]
            half = stats.t.ppf(0.975, k - 1) * row["sd"] / math.sqrt(k)
            covered[name][1] += abs(row["mean"] - value) <= half
    se = math.sqrt(0.95 * 0.05 / datasets)
    print(f"{datasets} datasets of {n} + {n} images ({p} pixels, a = {amplitude}), K = {k} "
          f"holdout splits of half each class; binomial SE of a coverage {se:.3f}")  # fmt: skip
    print("| figure of merit | truth | corrected resampled t | naive t (S²/K) |")
    print("|---|---|---|---|")
    for name, (corrected, naive) in covered.items():
        print(f"| {name} | {truth[name]:.4f} | {corrected / datasets:.3f} | "
              f"{naive / datasets:.3f} |")  # fmt: skip


def paired(datasets: int, n: int = 300, side: int = 2) -> None:
    from torchstereo import compare

    rng = np.random.default_rng(3)
    contrasts, noise = (0.4, 0.3), (0.6, 0.9)
    covered_auc = covered_snr = 0
    for _ in range(datasets):
        latent = rng.normal(size=(2, n, side, side))
        modalities = {}
        for name, contrast, sd in zip(("a", "b"), contrasts, noise):
            own = rng.normal(size=(2, n, side, side)) * sd
            modalities[name] = (latent[0] + own[0], latent[1] + own[1] + contrast)
        c = compare(modalities)
        true_auc, true_snr = {}, {}
        for name, contrast, sd in zip(("a", "b"), contrasts, noise):
            w, s = c.results[name].template, np.full(side * side, contrast)
            true_auc[name] = phi(w @ s / math.sqrt(2 * (1 + sd**2) * (w @ w)))
            true_snr[name] = math.sqrt(s @ s / (1 + sd**2))
        d, e = c.auc_difference[("a", "b")], c.snr_difference[("a", "b")]
        covered_auc += d["ci_low"] <= true_auc["a"] - true_auc["b"] <= d["ci_high"]
        covered_snr += e["ci_low"] <= true_snr["a"] - true_snr["b"] <= e["ci_high"]
    se = math.sqrt(0.95 * 0.05 / datasets)
    print(f"{datasets} paired studies of {n} + {n} cases, {side * side} pixels, half tested; "
          f"binomial SE {se:.3f}: ΔAUC (DeLong) {covered_auc / datasets:.3f}, "
          f"ΔSNR {covered_snr / datasets:.3f}")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    one = commands.add_parser("splits")
    one.add_argument("--datasets", type=int, default=200)
    one.add_argument("--splits", type=int, default=10)
    two = commands.add_parser("paired")
    two.add_argument("--datasets", type=int, default=400)
    options = parser.parse_args(argv)
    logging.getLogger("torchstereo").setLevel(logging.WARNING)
    if options.command == "splits":
        splits(options.datasets, options.splits)
    else:
        paired(options.datasets)


if __name__ == "__main__":
    main()

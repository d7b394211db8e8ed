"""Validation of observe() on Gaussian images of known SNR (docs/RESULTS.md, Observers on
given images). Usage: python docs/validate_user_images.py [REPLICATES]

16×16 images, white or correlated (a Gaussian blur of the white field, so K is circulant and
known), a Gaussian spot of known Δ: the true SNR is sqrt(Δᵀ K⁻¹ Δ). Each replicate draws new
images and runs observe() under both splits; the table gives how often each interval covers its
truth: the SNR interval the ideal SNR, the empirical-AUC interval the AUC of the template that
was trained (its true SNR wᵀΔ / sqrt(wᵀKw) from the true Δ and K); the last column how often
the SNR-based AUC Φ(SNR/√2) of the estimate lies inside the empirical AUC's interval.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from scipy import special

from torchstereo import observe

SHAPE, N = (16, 16), 10000


def case(correlated: bool):
    p = SHAPE[0] * SHAPE[1]
    ky, kx = np.meshgrid(*(np.fft.fftfreq(n) for n in SHAPE), indexing="ij")
    blur = np.exp(-2 * np.pi**2 * (kx**2 + ky**2)) if correlated else np.ones(SHAPE)
    basis = np.eye(p).reshape(p, *SHAPE)
    covariance = np.real(np.fft.ifft2(np.fft.fft2(basis) * blur**2)).reshape(p, p)
    y, x = np.indices(SHAPE) - (np.array(SHAPE)[:, None, None] - 1) / 2
    signal = (0.25 if correlated else 0.35) * np.exp(-(x**2 + y**2) / 8)
    return blur, covariance, signal


def replicate(seed: int, correlated: bool, split: str):
    blur, covariance, signal = case(correlated)
    rng = np.random.default_rng([seed, correlated])

    def draw():
        return np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((N, *SHAPE))) * blur))

    absent = draw().astype(np.float32)
    present = (draw() + signal).astype(np.float32)
    r = observe(absent, present, split=split, seed=seed)
    delta = signal.reshape(-1)
    snr_true = math.sqrt(delta @ np.linalg.solve(covariance, delta))
    w = r.template
    auc_template = special.ndtr((w @ delta) / math.sqrt(w @ covariance @ w) / math.sqrt(2))
    return {
        "snr_true": snr_true,
        "snr": r.snr["snr"],
        "snr_covered": r.snr["ci_low"] < snr_true < r.snr["ci_high"],
        "auc_ideal": float(special.ndtr(snr_true / math.sqrt(2))),
        "auc_template": float(auc_template),
        "auc": r.auc,
        "auc_covered": r.decision["ci_low"] < auc_template < r.decision["ci_high"],
        "auc_width": r.decision["ci_high"] - r.decision["ci_low"],
        "phi_in_auc_ci": r.decision["ci_low"] < r.snr["auc_from_snr"] < r.decision["ci_high"],
    }


def main(replicates: int) -> None:
    print(f"{replicates} replicates, {N} + {N} images of 16×16, 95% intervals")
    print(
        "| noise | split | true SNR | mean SNR | SNR CI covers | Φ(SNR/√2) ideal | "
        "mean AUC of trained template | mean empirical AUC | AUC CI covers | mean AUC CI width | "
        "Φ(estimated SNR/√2) in AUC CI |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for correlated in (False, True):
        for split in ("holdout", "resubstitution"):
            start = time.perf_counter()
            rows = [replicate(seed, correlated, split) for seed in range(replicates)]
            mean = {key: float(np.mean([row[key] for row in rows])) for key in rows[0]}
            print(
                f"| {'correlated' if correlated else 'white'} | {split} | {mean['snr_true']:.4f} | "
                f"{mean['snr']:.4f} | {mean['snr_covered']:.0%} | {mean['auc_ideal']:.4f} | "
                f"{mean['auc_template']:.4f} | {mean['auc']:.4f} | {mean['auc_covered']:.0%} | "
                f"{mean['auc_width']:.4f} | {mean['phi_in_auc_ci']:.0%} |",
                flush=True,
            )
            print(f"  ({time.perf_counter() - start:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)

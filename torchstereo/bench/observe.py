"""``python -m torchstereo.bench observe``: ``observe()`` on arrays beside a NumPy LG-CHO.

Two cases, each timed through the public call only, interleaved with its baseline in the
same process so that a change of load hits both alike (medians over ``--repeats`` rounds):

- ``lg-cho``: ``--train`` + ``--train`` training and ``--test`` + ``--test`` test images of
  ``--size``², 5 Laguerre–Gauss channels (width 8 pixels), given as
  ``observe(absent, present, test=(absent_test, present_test), channels=...)``, against the
  same LG-CHO written with NumPy alone: channel outputs, pooled covariance, template, test
  decision variables and the Mann–Whitney AUC (by ranks). Target: ``observe()`` ≤ 2× NumPy.
- ``pixels``: 400 + 400 images of 16 × 16 (holdout split, Hotelling on the pixels, valid
  interval, DeLong interval of the AUC), after a warm-up. Target: ≤ 0.1 s.

The two AUCs of the first case are printed side by side: they agree to round-off.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from torchstereo.bench._common import header, interleaved_medians, plain


def numpy_lg_cho(train, test, channels: np.ndarray) -> float:
    """The test AUC of an LG-CHO in NumPy: v = Uᵀg, K = (M_a + M_p)/(m + n − 2), w = K⁻¹Δ."""
    from scipy.stats import rankdata

    u = channels.reshape(len(channels), -1).T
    va, vp = (x.reshape(len(x), -1) @ u for x in train)
    scatter = sum((v - v.mean(0)).T @ (v - v.mean(0)) for v in (va, vp))
    template = np.linalg.solve(scatter / (len(va) + len(vp) - 2), vp.mean(0) - va.mean(0))
    ta, tp = (x.reshape(len(x), -1) @ u @ template for x in test)
    ranks = rankdata(np.concatenate([ta, tp]))
    return float((ranks[len(ta) :].sum() - len(tp) * (len(tp) + 1) / 2) / (len(ta) * len(tp)))


def _images(rng, n: int, size: int, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = np.mgrid[:size, :size] - (size - 1) / 2
    signal = amplitude * np.exp(-(rows**2 + cols**2) / (2 * 4.0))
    absent = rng.normal(size=(n, size, size)).astype(np.float32)
    present = (rng.normal(size=(n, size, size)) + signal).astype(np.float32)
    return absent, present


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m torchstereo.bench observe",
        description=plain(__doc__).split("\n", 1)[0],
    )
    ap.add_argument("--train", type=int, default=2000, help="training images per class")
    ap.add_argument("--test", type=int, default=2000, help="test images per class")
    ap.add_argument("--size", type=int, default=64, help="image side of the LG-CHO case")
    ap.add_argument("--repeats", type=int, default=7)
    options = ap.parse_args(argv)
    from torchstereo import observe
    from torchstereo.channels import laguerre_gauss_2d

    logging.getLogger("torchstereo").setLevel(logging.WARNING)
    rng = np.random.default_rng(0)
    train = _images(rng, options.train, options.size, 0.15)
    test = _images(rng, options.test, options.size, 0.15)
    channels = {"kind": "laguerre_gauss", "n_channels": 5, "width": 8.0}
    u = laguerre_gauss_2d(5, 8.0, options.size).numpy()

    def ours():
        return observe(*train, test=test, channels=channels)

    def theirs():
        return numpy_lg_cho(train, test, u)

    header(
        f"lg-cho: {options.train} + {options.train} training, {options.test} + {options.test} "
        f"test images of {options.size}², 5 LG channels"
    )
    ours()  # warm-up: imports, the composed configuration
    t_ours, t_numpy = interleaved_medians([ours, theirs], repeats=options.repeats, min_seconds=0.0)
    print(f"observe(): {t_ours * 1e3:.1f} ms; NumPy LG-CHO: {t_numpy * 1e3:.1f} ms; "
          f"ratio {t_ours / t_numpy:.2f}× (target <= 2×)")  # fmt: skip
    print(f"test AUC: observe() {ours().auc:.10f}, NumPy {theirs():.10f}")

    small = _images(rng, 400, 16, 0.3)
    header("pixels: 400 + 400 images of 16², holdout, Hotelling on the pixels")
    observe(*small)
    (t_small,) = interleaved_medians(
        [lambda: observe(*small)], repeats=options.repeats, min_seconds=0.0
    )
    print(f"observe(): {t_small * 1e3:.1f} ms (target <= 100 ms)")


if __name__ == "__main__":
    main()

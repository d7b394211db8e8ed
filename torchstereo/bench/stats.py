"""``python -m torchstereo.bench stats``: covariance accumulation and SNR timing.

Prints, next to the float64 GEMM rate measured in the same process:

- accumulation of ``--images`` float32 images of ``--pixels`` values (paper: 60,000 × 2048,
  display-shifted N(128, 32)) in batches of ``--batch``: seconds, images/s and the rate of useful
  floating-point work counted as a symmetric rank-b update, b·p·(p + 1) FLOP per batch (half of
  a full GEMM's 2·b·p², which is also shown as "GEMM-equivalent"); target ≥ 70% of the GEMM rate;
- the time of a complete estimate (eigendecomposition, template, exact interval) at p = ``--pixels``
  for ``snr_unknown_means`` and ``snr_known_difference``; target < 2 s;
- the time of K′ for the stacked stereo pair;
- the time of one unknown-means interval (noncentral-F inversion) at paper size (m = n = 30,000,
  r = 2048) for SNR 0 to 1e4, and at p = 8192, N = 1e6; target <= 50 ms each
  (``--only intervals`` runs this part alone);
- ``--only forms``: the Hotelling form of full-rank sample covariances (p = 512 to 4096, N − 2
  = p + 2 and 4p white-noise images) when that every eigenvalue is kept is shown by the shifted
  factorisation with λmax beside it, against the same form when ``eigvalsh`` decides
  (``stats.hotelling.ALL_KEPT_PROOF_P`` raised), the two alternated in the same process.

LAPACK's eigen-solvers are far slower when the cores are oversubscribed (threads waiting at
barriers); on a shared machine compare ``--threads 1``.

All times are medians over ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import torch

from torchstereo.bench._common import (
    gemm_flops,
    header,
    interleaved_medians,
    median_seconds,
    plain,
)
from torchstereo.stats import (
    CovarianceAccumulator,
    kprime_stereo,
    ncf_interval,
    snr_known_difference,
    snr_unknown_means,
)

INTERVAL_CASES = (  # (m, n, r): the paper's two classes of 30,000 images at p = 2048, the largest
    (30_000, 30_000, 2048),
    (500_000, 500_000, 8192),
)
INTERVAL_SNRS = (0.0, 1.0, 3.0, 30.0, 900.0, 1e4)


def _intervals(repeats: int) -> None:
    """Median time of one ``ncf_interval`` at the observed T whose expectation is each SNR."""
    for m, n, r in INTERVAL_CASES:
        total = m + n
        for snr in INTERVAL_SNRS:
            t = (total - 2) / (total - r - 3) * (snr**2 + r * total / (m * n))  # E[T]
            seconds = median_seconds(
                lambda t=t, m=m, n=n, r=r: ncf_interval(t, m, n, r), repeats=repeats
            )
            low, high = ncf_interval(t, m, n, r)
            print(
                f"ncf_interval m = n = {m}, r = {r}, SNR {snr:g}: {seconds * 1e3:7.2f} ms "
                f"(target <= 50 ms); [{low:.6g}, {high:.6g}]"
            )


FORM_SIZES = (512, 1024, 2048, 4096)


def _forms(repeats: int) -> None:
    """Median seconds of ``hotelling_form`` with and without the all-kept shortcut, alternated
    (:func:`~torchstereo.bench._common.interleaved_medians`), and the largest differences of
    T and of the cut between the two."""
    import torchstereo.stats.hotelling as hotelling

    proof_from = hotelling.ALL_KEPT_PROOF_P
    g = torch.Generator().manual_seed(1)

    def form(delta, covariance, shortcut: bool):
        hotelling.ALL_KEPT_PROOF_P = proof_from if shortcut else 10**9
        try:
            return hotelling.hotelling_form(delta, covariance)
        finally:
            hotelling.ALL_KEPT_PROOF_P = proof_from

    for p in FORM_SIZES:
        for images in (p + 4, 4 * p + 2):
            x = torch.randn(images, p, dtype=torch.float64, generator=g)
            covariance = CovarianceAccumulator(p).update(x).covariance
            delta = torch.full((p,), 0.05, dtype=torch.float64)
            calls = [functools.partial(form, delta, covariance, s) for s in (True, False)]
            shown, reference = (call() for call in calls)
            fast, slow = interleaved_medians(calls, repeats=repeats, min_seconds=0.0)
            print(
                f"hotelling_form p = {p}, N = {images}: {fast:6.3f} s shown against {slow:6.3f} "
                f"s by eigvalsh ({fast / slow:.2f}×); rank {shown.rank}/{reference.rank}, "
                f"T rel. diff {abs(shown.t - reference.t) / reference.t:.1e}, cut rel. diff "
                f"{abs(shown.threshold - reference.threshold) / reference.threshold:.1e}"
            )


def _accumulate(x: torch.Tensor, images: int, p: int) -> CovarianceAccumulator:
    acc = CovarianceAccumulator(p)
    done = 0
    while done < images:
        take = min(x.shape[0], images - done)
        acc.update(x[:take])
        done += take
    return acc


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m torchstereo.bench stats", description=plain(__doc__)
    )
    parser.add_argument("--images", type=int, default=60_000)
    parser.add_argument("--pixels", type=int, default=2048, help="p = 2 views × 32 × 32 by default")
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument(
        "--only",
        choices=("all", "intervals", "forms"),
        default="all",
        help="run one part of the benchmark",
    )
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.only == "intervals":
        header("stats: intervals")
        _intervals(args.repeats)
        return
    if args.only == "forms":
        header("stats: Hotelling forms, every eigenvalue kept")
        _forms(args.repeats)
        return
    p, images, batch = args.pixels, args.images, args.batch
    side = int(round((p // 2) ** 0.5))

    header("stats")
    g = torch.Generator().manual_seed(0)
    x = (128.0 + 32.0 * torch.randn(batch, p, generator=g)).to(torch.float32)
    # the baseline is measured right before each accumulation, so that every ratio compares
    # two measurements taken under the same load
    gemms, times = [], []
    for _ in range(args.repeats):
        gemms.append(gemm_flops(repeats=3))
        start = time.perf_counter()
        _accumulate(x, images, p)
        times.append(time.perf_counter() - start)
    useful = [images * p * (p + 1) / t for t in times]
    gemm, seconds = statistics.median(gemms), statistics.median(times)
    useful_median = images * p * (p + 1) / seconds
    ratio = statistics.median(u / g for u, g in zip(useful, gemms, strict=True))
    print(f"float64 GEMM (2048 × 4096 · 4096 × 2048): {gemm / 1e9:8.1f} GFLOP/s  [baseline]")
    print(
        f"accumulate {images} × {p} float32 (batches of {batch}): {seconds:7.2f} s, "
        f"{images / seconds:9.0f} images/s"
    )
    print(
        f"  symmetric-update rate b·p·(p+1)/t: {useful_median / 1e9:8.1f} GFLOP/s, "
        f"{ratio:5.1%} of the GEMM rate (median of paired ratios; target >= 70%)"
    )
    print(f"  GEMM-equivalent rate 2·b·p²/t: {2 * images * p * p / seconds / 1e9:.1f} GFLOP/s")

    # two classes of distinct images for the estimators
    y = (128.0 + 32.0 * torch.randn(batch, p, generator=g)).to(torch.float32)
    delta = torch.zeros(p, dtype=torch.float64)
    delta[p // 4] = 3.0
    absent = CovarianceAccumulator(p).update(x)
    present = CovarianceAccumulator(p).update(y + delta.float())
    covariance = absent.covariance
    seconds = median_seconds(lambda: torch.linalg.eigh(covariance), repeats=args.repeats)
    print(f"torch.linalg.eigh at p = {p}: {seconds:6.2f} s  [baseline]")
    for name, fn in (
        ("snr_unknown_means", lambda: snr_unknown_means(absent, present)),
        ("snr_known_difference (pooled)", lambda: snr_known_difference(delta, absent, present)),
    ):
        seconds = median_seconds(fn, repeats=args.repeats)
        r = fn()
        print(
            f"{name} at p = {p} (N = {absent.n + present.n}): {seconds:6.2f} s (target < 2 s); "
            f"SNR {r.snr:.3f} [{r.ci_low:.3f}, {r.ci_high:.3f}], rank {r.rank}"
        )
    if 2 * side * side == p:
        seconds = median_seconds(
            lambda: kprime_stereo(covariance, side, side), repeats=args.repeats
        )
        print(f"kprime_stereo {side}×{side} × 2 views: {seconds:6.3f} s")
    _intervals(args.repeats)

"""The estimator of a point on merged moments (docs/design.md, Statistics 2–3)."""

from __future__ import annotations

import warnings

from torchstereo.stats import CovarianceAccumulator, SNRResult


def interval_method(point) -> str:
    """The interval a point reports: ``estimator.interval``, with ``auto`` resolved to
    ``exact`` where the observer's data are Gaussian (white noise through a linear chain) and
    ``influence`` everywhere else (docs/design.md, Statistics 9)."""
    method = point.estimator.interval
    if method == "auto":
        return "exact" if point.observer.gaussian_data else "influence"
    return method


def sample_rows(points, n_images: int) -> int:
    """Images per class stream whose readout vectors the main pass keeps for the interval
    (``estimator.interval_sample``, at most ``n_images``; none for the theoretical estimator)."""
    spec = points[0].estimator
    return min(int(spec.interval_sample), int(n_images)) if spec.classes else 0


def estimate(
    point,
    absent: CovarianceAccumulator,
    present: CovarianceAccumulator | None,
    *,
    final: bool,
    samples: tuple | None = None,
) -> SNRResult | None:
    """Unknown means (Δ estimated) or known Δ; ``None`` while too few images (not at the end).

    ``samples``: the readout vectors ``(k, p)`` of a sample of each class (absent, present):
    then the interval is :func:`interval_method`'s, with the non-Gaussian diagnostics
    (:func:`torchstereo.stats.with_interval`); without them the exact one.

    The pseudo-inverse rule is ``estimator.pinv`` (structural rank by default); too few images
    for the structural rank of the merged moments raise at the end. The warnings of the hard
    cases (a truncated rank with few images per pixel, an infinite SNR) are given for the final
    estimate only, not for every running one.
    """
    from torchstereo.stats import InfiniteSNRWarning, RankTruncationWarning, with_interval

    estimator = point.estimator.build()
    delta = None
    if estimator.needs_delta:
        delta = point.observer.delta()[: point.observer.p_accumulated]
    with warnings.catch_warnings():
        if not final:
            warnings.simplefilter("ignore", RankTruncationWarning)
            warnings.simplefilter("ignore", InfiniteSNRWarning)
        try:
            result = estimator.estimate(absent, present, delta=delta)
        except ValueError:
            if final:
                raise
            return None
    if samples is None or samples[0] is None:
        return result
    return with_interval(result, absent, present, *samples, method=interval_method(point))

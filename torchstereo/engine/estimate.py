"""The estimator of a point on merged moments (docs/design.md, Statistics 2–3)."""

from __future__ import annotations

import warnings

from torchstereo.stats import CovarianceAccumulator, SNRResult


def estimate(
    point, absent: CovarianceAccumulator, present: CovarianceAccumulator | None, *, final: bool
) -> SNRResult | None:
    """Unknown means (Δ estimated) or known Δ; ``None`` while too few images (not at the end).

    The pseudo-inverse rule is ``estimator.pinv`` (structural rank by default); too few images
    for the structural rank of the merged moments raise at the end. The warnings of the hard
    cases (a truncated rank with few images per pixel, an infinite SNR) are given for the final
    estimate only, not for every running one.
    """
    from torchstereo.stats import (
        InfiniteSNRWarning,
        RankTruncationWarning,
        snr_known_difference,
        snr_unknown_means,
    )

    spec = point.estimator
    with warnings.catch_warnings():
        if not final:
            warnings.simplefilter("ignore", RankTruncationWarning)
            warnings.simplefilter("ignore", InfiniteSNRWarning)
        try:
            if spec.name == "unknown_means":
                return snr_unknown_means(absent, present, level=spec.level, pinv=spec.pinv)
            delta = point.observer.delta()[: point.observer.p_accumulated]
            pooled = present if spec.pooled else None
            return snr_known_difference(delta, absent, pooled, level=spec.level, pinv=spec.pinv)
        except ValueError:
            if final:
                raise
            return None

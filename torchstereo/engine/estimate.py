"""The estimator of a point on merged moments (docs/design.md, Statistics 2–3)."""

from __future__ import annotations

from torchstereo.stats import CovarianceAccumulator, SNRResult


def estimate(
    point, absent: CovarianceAccumulator, present: CovarianceAccumulator | None, *, final: bool
) -> SNRResult | None:
    """Unknown means (Δ estimated) or known Δ; ``None`` while too few images (not at the end)."""
    from torchstereo.stats import snr_known_difference, snr_unknown_means

    spec = point.estimator
    try:
        if spec.name == "unknown_means":
            return snr_unknown_means(absent, present, level=spec.level, rtol=spec.rtol)
        delta = point.observer.delta()[: point.observer.p_accumulated]
        pooled = present if spec.pooled else None
        return snr_known_difference(delta, absent, pooled, level=spec.level, rtol=spec.rtol)
    except ValueError:
        if final:
            raise
        return None

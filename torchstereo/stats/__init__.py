"""torchstereo.stats: from rendered images to the figure of merit (paper Sections 2.2 and 2.5).

- :mod:`.moments`: streaming float64 mean/covariance with exact Chan merges (Eq. 24),
  checkpointable and mergeable over Lightning Fabric ranks.
- :mod:`.hotelling`: ``Δᵀ K⁺ Δ`` with an eigendecomposition pseudo-inverse (Eq. 4), the
  structural rank and the optional truncation (:class:`PinvRule`).
- :mod:`.estimators`: theoretical, known-difference and unknown-means SNR estimators (Eq. 22–23).
- :mod:`.influence`: the interval for non-Gaussian images, the exact one rescaled by the
  influence-function SE ratio of the decision variable (:func:`with_interval`).
- :mod:`.intervals`: γ, exact χ² and noncentral-F intervals (a noncentral-F CDF valid for
  λ up to 1e14), AUC and M-AFC percent correct.
- :mod:`.kprime`: the stationary covariance view K′ (Eq. 25–27).
- :mod:`.paired`: the paired ΔAUC of two modalities on the same cases (DeLong et al. 1988) and
  the corrected resampled t interval of repeated train/test splits (Nadeau & Bengio 2003).
- :mod:`.roc`: the empirical AUC (Mann–Whitney) of test decision variables with DeLong or
  bootstrap intervals, the empirical ROC curve and the decision-variable SNR.

Example:
    >>> import torch
    >>> from torchstereo.stats import CovarianceAccumulator, snr_unknown_means
    >>> g = torch.Generator().manual_seed(0)
    >>> absent, present = CovarianceAccumulator(4), CovarianceAccumulator(4)
    >>> _ = absent.update(torch.randn(500, 4, generator=g))
    >>> _ = present.update(torch.randn(500, 4, generator=g) + 0.5)
    >>> r = snr_unknown_means(absent, present)
    >>> r.ci_low < r.snr < r.ci_high, r.rank
    (True, 4)
"""

from .estimators import (
    ESTIMATORS,
    InfiniteSNRWarning,
    RankTruncationWarning,
    SNRResult,
    influence_per_image,
    min_images,
    snr_known_difference,
    snr_theoretical,
    snr_unknown_means,
    with_interval,
)
from .hotelling import HotellingForm, PinvRule, hotelling_form
from .intervals import (
    auc_from_snr,
    chi2_interval,
    chi2_interval_rootfind,
    gamma2,
    gamma_unbiased,
    mafc_percent_correct,
    ncf_cdf,
    ncf_interval,
)
from .kprime import kprime, kprime_stereo
from .moments import (
    DEFAULT_MAX_BYTES,
    CovarianceAccumulator,
    Moments,
    batch_moments,
    mean_difference,
    merge_moments,
)
from .paired import (
    delong_difference,
    delong_pairs,
    influence_correlation,
    paired_snr_difference,
    repeated_split_interval,
)
from .roc import (
    AUCResult,
    bootstrap_auc_interval,
    decision_snr,
    delong_interval,
    empirical_auc,
    placement_values,
    plot_roc,
    roc_curve,
    summarize_decisions,
)

__all__ = [
    "AUCResult",
    "CovarianceAccumulator",
    "DEFAULT_MAX_BYTES",
    "ESTIMATORS",
    "HotellingForm",
    "InfiniteSNRWarning",
    "Moments",
    "PinvRule",
    "RankTruncationWarning",
    "SNRResult",
    "auc_from_snr",
    "batch_moments",
    "bootstrap_auc_interval",
    "chi2_interval",
    "chi2_interval_rootfind",
    "decision_snr",
    "delong_difference",
    "delong_interval",
    "delong_pairs",
    "empirical_auc",
    "gamma2",
    "gamma_unbiased",
    "hotelling_form",
    "influence_correlation",
    "influence_per_image",
    "kprime",
    "kprime_stereo",
    "mafc_percent_correct",
    "mean_difference",
    "merge_moments",
    "min_images",
    "ncf_cdf",
    "ncf_interval",
    "placement_values",
    "plot_roc",
    "paired_snr_difference",
    "repeated_split_interval",
    "roc_curve",
    "snr_known_difference",
    "snr_theoretical",
    "snr_unknown_means",
    "summarize_decisions",
    "with_interval",
]

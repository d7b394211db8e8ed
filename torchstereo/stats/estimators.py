"""Hotelling SNR estimators with exact intervals (paper Section 2.2, Eq. 4, 22–23).

Three situations (docs/design.md, Statistics 1–3; N = m + n, m signal-absent and n signal-present
images; r = the rank of the pseudo-inverse used, which replaces p everywhere; by default the
structural rank, the number of eigenvalues above λmax·p·eps):

``snr_theoretical``
    K and Δ known (Ideal2D_T): ``SNR = sqrt(Δᵀ K⁺ Δ)``; nothing is estimated.
``snr_known_difference``
    Δ known, covariance estimated with k degrees of freedom, ``k·S ~ Wishart(k)``: from the
    signal-absent images alone (k = m − 1), or pooled over both classes about the adjusted
    means ṽ₁ = (Σv₁ + Σv₂ − nΔ)/N, ṽ₂ = ṽ₁ + Δ (k = N − 1; Wunderlich & Noo 2013). Writing
    e = Δ̂ − Δ for the error of the observed mean difference, the pooled scatter is
    ``M₁ + M₂ + (mn/N)·e eᵀ`` (the Chan cross term of the shifted samples). With T = Δᵀ S⁺ Δ:
    ``k·SNR²/T ~ χ²(k − r + 1)``, so the unbiased ``SNR = γ(k, r)·sqrt(T)`` (Eq. 22),
    the unbiased ``SNR² = (k − r − 1)/k · T`` and the exact χ² interval.
``snr_unknown_means``
    Δ = Δ̂ estimated too (Stereo_V with MIP; Wunderlich, Noo, Gallas & Heilbrun 2015):
    S = (M₁ + M₂)/(N − 2), ``E[T] = (N − 2)/(N − r − 3)·(SNR² + rN/(mn))``, so
    ``SNR²_u = (N − r − 3)/(N − 2)·T − rN/(mn)`` (may be negative; ``snr = sqrt(max(SNR²_u, 0))``),
    and the exact interval from the noncentral F.

Hard cases (docs/design.md, Statistics): the minimum image counts use the structural rank r_s,
whatever the pseudo-inverse rule; a truncating rule (``atol``/``rtol``) that cuts below r_s
while (degrees of freedom)/p < 10 gives a :class:`RankTruncationWarning`; a Δ with a component
on pixels (directions) that never vary gives ``snr = inf``, ``snr_infinite = True`` and an
:class:`InfiniteSNRWarning`.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .hotelling import HotellingForm, as_pinv_rule, as_vector, hotelling_form
from .influence import (
    INTERVAL_METHODS,
    decision_moments,
    gaussian_influence_variance,
    influence_values,
    influence_variance,
    scaled_interval,
)
from .intervals import auc_from_snr, chi2_interval, gamma_unbiased, ncf_interval
from .moments import CovarianceAccumulator, mean_difference
from .threads import import_beside

__all__ = [
    "ESTIMATORS",
    "ESTIMATOR_TYPES",
    "Estimator",
    "KnownDifference",
    "Theoretical",
    "UnknownMeans",
    "pooled_covariance",
    "InfiniteSNRWarning",
    "RankTruncationWarning",
    "SNRResult",
    "snr_theoretical",
    "snr_known_difference",
    "snr_unknown_means",
    "min_images",
    "with_interval",
    "influence_per_image",
]

#: Below this many degrees of freedom per pixel a truncated rank is warned about: the smallest
#: sample eigenvalues then fall below a fixed cut by chance, in directions of real variance.
TRUNCATION_WARNING_RATIO = 10.0


class RankTruncationWarning(UserWarning):
    """A truncating pseudo-inverse rule cut below the structural rank with few images per pixel."""


class InfiniteSNRWarning(UserWarning):
    """Δ has a component on pixels (directions) of zero variance: the SNR is infinite."""


@dataclass(frozen=True, kw_only=True)
class SNRResult:
    """One Hotelling SNR estimate with its exact interval (the ``/snr`` group of results.h5).

    ``snr`` is the point estimate (unbiased where an unbiased estimator exists), ``snr_biased``
    is sqrt(T) (Eq. 4 on the estimate), ``snr2_unbiased`` the unbiased estimate of SNR² (NaN when
    it does not exist), ``ci_low``/``ci_high`` the exact interval at ``level``, ``auc*`` the same
    mapped through Φ(·/√2), ``gamma`` the Eq. 22 constant (``None`` unless Δ is known and K
    estimated), ``rank`` the rank r used in T and in every degree of freedom, ``rank_structural``
    the structural rank r_s (eigenvalues above λmax·p·eps; r = r_s unless ``pinv`` truncates),
    ``pinv`` the rule (``"structural"``, ``"atol=0.0001"``, ``"rtol=1e-06"``), ``pinv_threshold``
    the eigenvalue cut it applied, ``snr_infinite`` whether Δ has a component on directions of
    zero variance (then every SNR field is ``inf`` and the AUCs 1), ``p`` the data length,
    ``n_absent``/``n_present`` the image counts used and ``estimator`` one of :data:`ESTIMATORS`.
    ``delta`` is the Δ used and ``template`` the Hotelling template K⁺Δ over the kept
    eigenvalues, both float64 ``(p,)``.

    ``ci_method`` names what produced ``ci_low``/``ci_high``: ``"exact"`` (the Gaussian theory
    above) or ``"influence"`` (the exact interval rescaled for non-Gaussian images,
    :func:`with_interval`); ``ci_exact_low``/``ci_exact_high`` always hold the exact interval.
    The diagnostics of :func:`with_interval`: ``se_ratio`` (the influence-function SE over the
    Gaussian one, NaN when not measured), ``skewness_*`` and ``kurtosis_*`` (excess) of the
    decision variable wᵀg in each class, and ``interval_sample``, the images per class they
    were measured on (0: none).
    """

    snr: float
    snr_biased: float
    snr2_unbiased: float
    ci_low: float
    ci_high: float
    level: float
    auc: float
    auc_ci_low: float
    auc_ci_high: float
    gamma: float | None
    rank: int
    rank_structural: int
    pinv: str
    pinv_threshold: float
    snr_infinite: bool
    p: int
    n_absent: int
    n_present: int
    estimator: str
    delta: Tensor = field(repr=False)
    template: Tensor = field(repr=False)
    ci_method: str = "exact"
    ci_exact_low: float = math.nan
    ci_exact_high: float = math.nan
    se_ratio: float = math.nan
    skewness_absent: float = math.nan
    skewness_present: float = math.nan
    kurtosis_absent: float = math.nan
    kurtosis_present: float = math.nan
    interval_sample: int = 0

    def attrs(self) -> dict:
        """The scalar fields as a dict for HDF5 attributes (``gamma`` left out when ``None``)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Tensor) or value is None:
                continue
            out[f.name] = value
        return out


def _result(
    *, form: HotellingForm, rule, snr, snr2_unbiased, ci, level, gamma, delta, m, n, estimator
) -> SNRResult:
    t = form.t
    if form.infinite:
        t = snr = snr2_unbiased = math.inf
        ci = (math.inf, math.inf)
    return SNRResult(
        snr=float(snr),
        snr_biased=math.sqrt(t),
        snr2_unbiased=float(snr2_unbiased),
        ci_low=float(ci[0]),
        ci_high=float(ci[1]),
        ci_exact_low=float(ci[0]),
        ci_exact_high=float(ci[1]),
        level=float(level),
        auc=auc_from_snr(float(snr)),
        auc_ci_low=auc_from_snr(float(ci[0])),
        auc_ci_high=auc_from_snr(float(ci[1])),
        gamma=gamma,
        rank=int(form.rank),
        rank_structural=int(form.rank_structural),
        pinv=str(rule),
        pinv_threshold=float(form.threshold),
        snr_infinite=bool(form.infinite),
        p=int(delta.numel()),
        n_absent=int(m),
        n_present=int(n),
        estimator=estimator,
        delta=delta,
        template=form.template,
    )


def _warn(form: HotellingForm, rule, p: int, *, dof: int | None, estimator: str) -> None:
    """The warnings of the hard cases (module docstring), once the image counts are known good."""
    if form.infinite:
        warnings.warn(
            f"{estimator}: Δ has a component on directions of zero variance (|Δ| outside the "
            f"range of the covariance = {form.outside:.3g}·|Δ|, structural rank "
            f"{form.rank_structural} of p = {p}): the SNR is infinite; snr = inf, "
            "snr_infinite = True",
            InfiniteSNRWarning,
            stacklevel=3,
        )
    if dof is not None and form.rank < form.rank_structural and dof < TRUNCATION_WARNING_RATIO * p:
        warnings.warn(
            f"{estimator}: pinv {rule} keeps {form.rank} of the {form.rank_structural} "
            f"structural directions with {dof} degrees of freedom for p = {p} "
            f"(ratio {dof / p:.2g} < {TRUNCATION_WARNING_RATIO:g}): the sample eigenvalues "
            "below the cut carry real variance, and the Wishart theory of γ, the bias term and "
            "the intervals no longer holds; the default structural rule keeps them",
            RankTruncationWarning,
            stacklevel=3,
        )


def _check_accumulator(acc, name: str, p: int | None = None) -> CovarianceAccumulator:
    if not isinstance(acc, CovarianceAccumulator):
        raise ValueError(f"{name} must be a CovarianceAccumulator; got {type(acc).__name__}")
    if p is not None and acc.p != p:
        raise ValueError(
            f"{name} has p = {acc.p}, expected p = {p} (the length of delta / the other class)"
        )
    return acc


def _second_moment(covariance: Tensor, absent, present) -> Tensor:
    """Each pixel's mean square about zero, ``var + max(μ_a², μ_b²)``: the scale its round-off
    is measured against when deciding that a pixel never varies (``hotelling_form``)."""
    square = absent.mean.to(covariance.device) ** 2
    if present is not None:
        square = torch.maximum(square, present.mean.to(covariance.device) ** 2)
    return covariance.diagonal() + square


def _check_level(level: float) -> float:
    level = float(level)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1); got {level}")
    return level


def snr_theoretical(
    delta, covariance, rtol: float | None = None, *, atol: float | None = None, pinv=None
) -> SNRResult:
    """Hotelling SNR with K and Δ known (Ideal2D_T): ``sqrt(Δᵀ K⁺ Δ)`` (Eq. 4).

    ``delta (p,)``, ``covariance (p, p)`` (rank-deficient allowed: pseudo-inverse by the rule
    ``pinv`` or ``rtol``/``atol``, by default the structural one). Nothing is estimated, so the
    interval is the point itself (``level`` = 1), ``snr = snr_biased``, ``snr2_unbiased = T``,
    ``gamma = None``, ``n_absent = n_present = 0``. Δ outside the range of K gives ``snr = inf``.

    Example:
        >>> r = snr_theoretical(torch.tensor([3.0, 4.0]), torch.eye(2))
        >>> r.snr, r.rank, r.ci_low, r.ci_high
        (5.0, 2, 5.0, 5.0)
    """
    rule = as_pinv_rule(pinv, rtol=rtol, atol=atol)
    delta = as_vector(delta)
    form = hotelling_form(delta, covariance, pinv=rule)
    _warn(form, rule, delta.numel(), dof=None, estimator="theoretical")
    snr = math.sqrt(form.t)
    return _result(
        form=form, rule=rule, snr=snr, snr2_unbiased=form.t, ci=(snr, snr), level=1.0,
        gamma=None, delta=delta, m=0, n=0, estimator="theoretical",
    )  # fmt: skip


def snr_known_difference(
    delta, absent: CovarianceAccumulator, present: CovarianceAccumulator | None = None,
    level: float = 0.95, rtol: float | None = None, *, atol: float | None = None, pinv=None,
) -> SNRResult:  # fmt: skip
    """Unbiased SNR ``γ(k, r)·sqrt(Δᵀ S⁺ Δ)`` (Eq. 22) and exact χ² interval for a known Δ.

    ``delta (p,)`` is the known mean difference (signal). The covariance S comes from ``absent``
    alone (k = m − 1) or, when ``present`` is given, from both classes pooled about the adjusted
    means (k = N − 1). Requires ``k − r_s > 0`` for the structural rank r_s, i.e. at least
    r_s + 2 images in the covariance (:func:`min_images`), whatever the rule ``pinv``;
    ``snr2_unbiased = (k − r − 1)/k·T`` is NaN in the one case k = r + 1 where no unbiased
    estimate of SNR² exists.
    """
    rule = as_pinv_rule(pinv, rtol=rtol, atol=atol)
    level = _check_level(level)
    delta = as_vector(delta)
    p = delta.numel()
    absent = _check_accumulator(absent, "absent", p)
    m = absent.n
    if present is None:
        if m < 3:
            raise ValueError(f"known_difference needs at least 3 signal-absent images; got {m}")
        count, n, covariance = m, 0, absent.covariance
    else:
        present = _check_accumulator(present, "present", p)
        n = present.n
        if m < 1 or n < 1 or m + n < 3:
            raise ValueError(
                "pooled known_difference needs m, n >= 1 and N = m + n >= 3 images; "
                f"got m = {m}, n = {n}"
            )
        count = m + n
        error = mean_difference(absent, present) - delta
        covariance = absent.scatter_plus(present)
        covariance.add_(torch.outer(error, error), alpha=m * n / count).div_(count - 1)
    k = count - 1
    scale = _second_moment(covariance, absent, present)
    form = hotelling_form(delta, covariance, pinv=rule, second_moment=scale, assume_symmetric=True)
    r, structural = form.rank, form.rank_structural
    if k - structural <= 0:
        raise ValueError(
            f"known_difference needs k - rank > 0 for the structural rank: at least "
            f"rank + 2 = {structural + 2} images in the covariance (at most p + 2 = {p + 2}); got "
            f"{count} ({'signal-absent' if present is None else 'both classes'}), whose estimate "
            f"has structural rank {structural}"
        )
    _warn(form, rule, p, dof=k, estimator="known_difference")
    gamma = gamma_unbiased(k, r)
    snr2 = (k - r - 1) / k * form.t if k - r - 1 > 0 else math.nan
    return _result(
        form=form, rule=rule, snr=gamma * math.sqrt(form.t), snr2_unbiased=snr2,
        ci=chi2_interval(form.t, k, r, level), level=level, gamma=gamma, delta=delta, m=m, n=n,
        estimator="known_difference",
    )  # fmt: skip


def snr_unknown_means(
    absent: CovarianceAccumulator, present: CovarianceAccumulator, level: float = 0.95,
    rtol: float | None = None, *, atol: float | None = None, pinv=None,
) -> SNRResult:  # fmt: skip
    """Unbiased SNR² and exact noncentral-F interval when Δ is the observed mean difference.

    ``Δ̂ = present.mean − absent.mean``, ``S = (M_absent + M_present)/(N − 2)``, ``T = Δ̂ᵀ S⁺ Δ̂``;
    ``snr2_unbiased = (N − r − 3)/(N − 2)·T − rN/(mn)``, ``snr = sqrt(max(snr2_unbiased, 0))``,
    interval by inverting the noncentral-F CDF in λ (:func:`~.intervals.ncf_interval`). Requires
    m, n >= 1 and ``N >= r_s + 4`` for the structural rank r_s, whatever the rule ``pinv``.
    """
    rule = as_pinv_rule(pinv, rtol=rtol, atol=atol)
    level = _check_level(level)
    absent = _check_accumulator(absent, "absent")
    present = _check_accumulator(present, "present", absent.p)
    m, n = absent.n, present.n
    total = m + n
    if m < 1 or n < 1 or total < 5:
        raise ValueError(
            "unknown_means needs m, n >= 1 and N = m + n >= rank + 4 >= 5 images; "
            f"got m = {m}, n = {n}"
        )
    delta = mean_difference(absent, present)
    covariance = pooled_covariance(absent, present)
    scale = _second_moment(covariance, absent, present)
    root_finder = import_beside("scipy.optimize")  # ncf_interval's, loaded beside the form
    form = hotelling_form(delta, covariance, pinv=rule, second_moment=scale, assume_symmetric=True)
    root_finder.join()
    r, structural = form.rank, form.rank_structural
    if total - structural - 3 <= 0:
        raise ValueError(
            f"unknown_means needs N - rank - 3 > 0 for the structural rank: at least "
            f"rank + 4 = {structural + 4} images in all (at most p + 4 = {absent.p + 4}); got "
            f"N = {total} (m = {m}, n = {n}), whose covariance estimate has structural rank "
            f"{structural}"
        )
    _warn(form, rule, absent.p, dof=total - 2, estimator="unknown_means")
    snr2 = (total - r - 3) / (total - 2) * form.t - r * total / (m * n)
    ci = (math.inf, math.inf) if form.infinite else ncf_interval(form.t, m, n, r, level)
    return _result(
        form=form, rule=rule, snr=math.sqrt(max(snr2, 0.0)), snr2_unbiased=snr2, ci=ci,
        level=level, gamma=None, delta=delta, m=m, n=n, estimator="unknown_means",
    )  # fmt: skip


def with_interval(
    result: SNRResult,
    absent: CovarianceAccumulator,
    present: CovarianceAccumulator | None,
    absent_sample,
    present_sample=None,
    *,
    method: str = "influence",
) -> SNRResult:
    """``result`` with the interval of ``method`` and the non-Gaussian diagnostics
    (torchstereo.stats.influence).

    ``absent``/``present`` are the accumulators ``result`` was estimated from (the class
    variances s_c² of the decision variable come from their full scatters);
    ``absent_sample``/``present_sample`` are ``(k, p)`` readout vectors of a sample of each
    class (k ≥ 4; ``present_sample`` is not used when the covariance came from the
    signal-absent images alone). ``method``: ``"influence"`` sets ``ci_low``/``ci_high`` to the
    exact interval rescaled by the SE ratio; ``"exact"`` keeps the exact interval and records
    the diagnostics only. An infinite SNR and the theoretical estimator are returned with the
    diagnostics unset.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> a, b = torch.randn(2000, 4, generator=g), torch.randn(2000, 4, generator=g) + 0.3
        >>> acc_a, acc_b = CovarianceAccumulator(4).update(a), CovarianceAccumulator(4).update(b)
        >>> r = with_interval(snr_unknown_means(acc_a, acc_b), acc_a, acc_b, a, b)
        >>> r.ci_method, abs(r.se_ratio - 1) < 0.1
        ('influence', True)
    """
    if method not in INTERVAL_METHODS:
        raise ValueError(f"method must be one of {INTERVAL_METHODS}; got {method!r}")
    if result.estimator == "theoretical" or result.snr_infinite:
        return result
    pooled = _pooled(result)
    m, n = result.n_absent, result.n_present
    first = decision_moments(*_decisions(result, absent, absent_sample, "absent"))
    second = None
    if pooled:
        second = decision_moments(*_decisions(result, present, present_sample, "present"))
    t = result.snr_biased**2
    observed = influence_variance(first, second, m, n, estimator=result.estimator)
    gaussian = gaussian_influence_variance(t, m, n, estimator=result.estimator, pooled=pooled)
    ratio = math.sqrt(max(observed, 0.0) / gaussian) if gaussian > 0.0 else math.nan
    low, high = result.ci_exact_low, result.ci_exact_high
    if method == "influence" and math.isfinite(ratio):
        low, high = scaled_interval(result.snr, low, high, ratio)
    else:
        method = "exact"
    return dataclasses.replace(
        result,
        ci_low=low,
        ci_high=high,
        auc_ci_low=auc_from_snr(low),
        auc_ci_high=auc_from_snr(high),
        ci_method=method,
        se_ratio=ratio,
        skewness_absent=first.skewness,
        kurtosis_absent=first.excess_kurtosis,
        skewness_present=math.nan if second is None else second.skewness,
        kurtosis_present=math.nan if second is None else second.excess_kurtosis,
        interval_sample=min(first.n_sample, first.n_sample if second is None else second.n_sample),
    )


def _pooled(result: SNRResult) -> bool:
    """Whether the covariance of ``result`` came from both classes."""
    return result.estimator == "unknown_means" or result.n_present > 0


def _decisions(result: SNRResult, acc: CovarianceAccumulator, sample, name: str):
    """The centred decision variables u = wᵀ(g − ḡ) of a ``(k, p)`` sample of one class
    (about the class mean) and the class variance s² = wᵀ M w/(n − 1) from its scatter."""
    w = result.template
    sample = torch.as_tensor(sample)
    if sample.dim() != 2 or sample.shape[1] != w.numel():
        raise ValueError(
            f"{name}_sample must have shape (k, {w.numel()}); got {tuple(sample.shape)}"
        )
    variance = acc.scatter_form(w) / (acc.n - 1)
    return acc.centred_dot(sample.to(w.device), w), variance


def influence_per_image(
    result: SNRResult,
    absent: CovarianceAccumulator,
    present: CovarianceAccumulator | None,
    absent_sample,
    present_sample=None,
) -> tuple[Tensor, Tensor | None] | None:
    """The relative influence ψ/T of each sampled image of each class on T̂
    (torchstereo.stats.influence.influence_values), for paired intervals between estimates
    from the same images: ``Var(ln T̂) ≈ Σ_c n_c·mean(φ_c²)``. ``None`` where there is none
    (the theoretical estimator, an infinite or zero statistic)."""
    t = result.snr_biased**2
    if result.estimator == "theoretical" or result.snr_infinite or not t > 0.0:
        return None
    pooled = _pooled(result)
    m, n = result.n_absent, result.n_present
    common = {"estimator": result.estimator, "pooled": pooled}
    u, variance = _decisions(result, absent, absent_sample, "absent")
    first = influence_values(u, variance, m, n, cls="absent", **common) / t
    if not pooled:
        return first, None
    u, variance = _decisions(result, present, present_sample, "present")
    return first, influence_values(u, variance, m, n, cls="present", **common) / t


def min_images(estimator: str, rank: int) -> int:
    """Smallest number of images in the covariance estimate for an estimate of rank ``rank``.

    - ``"theoretical"``: 0 (K is given).
    - ``"known_difference"`` (covariance from the signal-absent images alone): ``rank + 2``
      signal-absent images m (k = m − 1 > r).
    - ``"known_difference_pooled"`` (both classes about the adjusted means): ``rank + 2`` images
      in all, N = m + n (k = N − 1 > r), with m, n >= 1.
    - ``"unknown_means"``: ``rank + 4`` images in all, N = m + n (N − r − 3 > 0), with m, n >= 1;
      an even split needs ``ceil((rank + 4)/2)`` per class.

    ``rank`` is the structural rank r_s (the estimators refuse below these counts whatever the
    pseudo-inverse rule). With the known-difference counts, ``snr2_unbiased`` is finite from one
    image more on. The structural rank is not known before the data are seen; the number of
    pixels p bounds it, so ``min_images(name, p)`` is the check of a configuration.
    """
    needs = {
        "theoretical": 0,
        "known_difference": rank + 2,
        "known_difference_pooled": rank + 2,
        "unknown_means": rank + 4,
    }
    if estimator not in needs:
        raise ValueError(f"estimator must be one of {tuple(needs)}; got {estimator!r}")
    if isinstance(rank, bool) or not isinstance(rank, int) or rank < 1:
        raise ValueError(f"rank must be an integer >= 1; got {rank!r}")
    return needs[estimator]


def pooled_covariance(absent: CovarianceAccumulator, present: CovarianceAccumulator) -> Tensor:
    """``S = (M_absent + M_present)/(m + n − 2)``: the covariance of two classes pooled about
    their own means (docs/design.md, Statistics 3), float64 ``(p, p)``."""
    return absent.scatter_plus(present).div_(absent.n + present.n - 2)


class Estimator:
    """One Hotelling SNR estimator: the image classes it samples, the images it needs, its
    estimate with the exact interval, and the covariance it reports.

    A new estimator is one subclass registered in :data:`ESTIMATOR_TYPES`; the engine reads
    only these members (docs/design.md, Statistics 1–3).

    Args:
        level: confidence level of the exact interval.
        pinv: the pseudo-inverse rule (``PinvRule``, a mapping ``{atol, rtol}`` or ``None``).
    """

    name: str = ""
    #: The classes whose images are sampled: () for a known K and Δ.
    classes: tuple[str, ...] = ("absent", "present")
    #: Whether the estimate needs the known Δ.
    needs_delta = False

    def __init__(self, *, level: float = 0.95, pinv=None) -> None:
        self.level = float(level)
        self.pinv = as_pinv_rule(pinv)

    #: The counting rule of :func:`min_images` that this estimator's estimate follows.
    images_rule = "unknown_means"

    def min_images(self, p: int) -> int:
        """Fewest images in the covariance estimate for p pixels (the bound of the rank)."""
        return min_images(self.images_rule, p)

    def estimate(self, absent, present=None, *, delta=None) -> SNRResult:
        """The estimate and its exact interval from the moments (each subclass's formula)."""
        raise NotImplementedError(f"{type(self).__name__} must implement estimate()")

    def covariance(self, absent, present=None) -> Tensor:
        """The covariance estimate ``results.h5`` reports."""
        return absent.covariance

    def __repr__(self) -> str:
        return f"{type(self).__name__}(level={self.level}, pinv={self.pinv})"


class Theoretical(Estimator):
    """K and Δ known (Ideal2D_T): ``sqrt(Δᵀ K⁺ Δ)`` (:func:`snr_theoretical`)."""

    name = "theoretical"
    classes = ()
    needs_delta = True

    def min_images(self, p: int) -> int:
        return 0

    def estimate(self, absent=None, present=None, *, delta=None, covariance=None) -> SNRResult:
        return snr_theoretical(delta, covariance, pinv=self.pinv)

    def covariance(self, absent=None, present=None):
        raise ValueError("the theoretical estimator is given K; it estimates none")


class KnownDifference(Estimator):
    """Δ known, K from the signal-absent images, or from both classes about the adjusted means
    when ``pooled`` (:func:`snr_known_difference`)."""

    name = "known_difference"
    needs_delta = True

    def __init__(self, *, level: float = 0.95, pinv=None, pooled: bool = False) -> None:
        super().__init__(level=level, pinv=pinv)
        self.pooled = bool(pooled)
        self.classes = ("absent", "present") if self.pooled else ("absent",)

    def min_images(self, p: int) -> int:
        return min_images("known_difference_pooled" if self.pooled else "known_difference", p)

    def estimate(self, absent, present=None, *, delta=None) -> SNRResult:
        pooled = present if self.pooled else None
        return snr_known_difference(delta, absent, pooled, level=self.level, pinv=self.pinv)


class UnknownMeans(Estimator):
    """Δ the difference of the class means, K pooled (:func:`snr_unknown_means`)."""

    name = "unknown_means"

    def estimate(self, absent, present=None, *, delta=None) -> SNRResult:
        return snr_unknown_means(absent, present, level=self.level, pinv=self.pinv)

    def covariance(self, absent, present=None) -> Tensor:
        return absent.covariance if present is None else pooled_covariance(absent, present)


#: The estimators by name: the one registry the configuration and the engine read.
ESTIMATOR_TYPES: dict[str, type[Estimator]] = {
    kind.name: kind for kind in (Theoretical, KnownDifference, UnknownMeans)
}
#: The estimators' names.
ESTIMATORS = tuple(ESTIMATOR_TYPES)

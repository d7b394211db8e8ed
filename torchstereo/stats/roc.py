"""Empirical ROC statistics of an observer's decision variables ``t = wᵀv``.

The SNR-based AUC ``Φ(SNR/√2)`` (docs/design.md, Statistics 4) holds for a Gaussian test
statistic. On the user's own images the decision variables of the test images give the
distribution-free figures of merit beside it, for m signal-absent values ``x`` and n
signal-present values ``y``:

- the empirical AUC, the Mann–Whitney statistic ``Â = U/(mn) = (1/mn) Σᵢ Σⱼ ψ(xᵢ, yⱼ)`` with
  ``ψ = 1`` if ``y > x``, ``½`` if tied, ``0`` otherwise; from the ranks of the pooled values,
  ``U = Σⱼ rank(yⱼ) − n(n + 1)/2`` (midranks for ties);
- DeLong's structural components (placement values, DeLong, DeLong & Clarke-Pearson 1988)
  ``V₁₀(yⱼ) = (1/m) Σᵢ ψ(xᵢ, yⱼ)``, one per signal-present value, and
  ``V₀₁(xᵢ) = (1/n) Σⱼ ψ(xᵢ, yⱼ)``, one per signal-absent value, from ranks as Sun & Xu (2014):
  ``V₁₀(yⱼ) = (rank of yⱼ among all − rank of yⱼ among y)/m`` and
  ``V₀₁(xᵢ) = 1 − (rank of xᵢ among all − rank of xᵢ among x)/n``, O((m + n) log(m + n)).
  Both average to Â, and ``Var(Â) = S₁₀/n + S₀₁/m`` with S the sample variances (ddof = 1);
- the DeLong interval on the logit scale, ``expit(logit Â ± z·SE/(Â(1 − Â)))``: it stays
  inside (0, 1) and, unlike ``Â ± z·SE`` clipped to [0, 1], keeps its coverage near AUC = 1
  (tests/test_stats_roc.py simulates both at AUC ≈ 0.99);
- a bootstrap interval (``scipy.stats.bootstrap``, each class resampled on its own);
- the empirical ROC curve, whose trapezoidal area is Â exactly, and the decision-variable SNR
  ``(ȳ − x̄)/sqrt((s₀² + s₁²)/2)``.

Degenerate samples. DeLong's variance is zero exactly when every pair compares alike: perfect
separation (Â = 1 or 0) or all values tied (Â = ½). A zero-width interval would claim
certainty, so there both intervals fall back to a distribution-free bound from the
``k = min(m, n)`` disjoint pairs ``(xᵢ, yᵢ)``, independent trials with mean AUC: all k came out
alike, which happens with probability at most ``AUC^k`` (all ``y > x``), ``(1 − AUC)^k`` (all
``y < x``) or ``(1 − 2|AUC − ½|)^k`` (all tied). With ``q = (α/2)^(1/k)``, the Clopper–Pearson
limit for k successes in k trials (Clopper & Pearson 1934), the intervals are ``[q, 1]``,
``[0, 1 − q]`` and ``[q/2, 1 − q/2]``, each wrong with probability below α/2; the standard
error is reported as NaN there.

References: E. R. DeLong, D. M. DeLong, D. L. Clarke-Pearson, Biometrics 44:837 (1988);
X. Sun, W. Xu, IEEE Signal Process. Lett. 21:1389 (2014); J. A. Hanley, B. J. McNeil,
Radiology 143:29 (1982) (Â as the Wilcoxon statistic); C. J. Clopper, E. S. Pearson,
Biometrika 26:404 (1934).

Example:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> r = summarize_decisions(rng.normal(0, 1, 200), rng.normal(1.5, 1, 300))
    >>> r.interval, r.ci_low < r.auc < r.ci_high, abs(r.auc - r.auc_from_snr_test) < 0.05
    ('delong', True, True)
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from .intervals import _check_level, auc_from_snr

__all__ = [
    "AUCResult",
    "bootstrap_auc_interval",
    "decision_snr",
    "delong_interval",
    "empirical_auc",
    "placement_values",
    "plot_roc",
    "roc_curve",
    "summarize_decisions",
]

BOOTSTRAP_METHODS = ("percentile", "basic", "BCa")
INTERVALS = ("delong", "bootstrap")
DELONG_SCALES = ("logit", "auc")
_BOOTSTRAP_BATCH_BYTES = 1 << 27  # memory for the indices and counts of one batch of resamples


def _decisions(values, name: str, *, minimum: int = 1) -> np.ndarray:
    """``values`` (NumPy, torch, list) as a 1-D float64 array of finite numbers, or ValueError.

    ``name`` is the parameter named in the error; ``minimum`` the fewest values allowed.
    """
    if hasattr(values, "detach"):  # a torch tensor, on any device
        if values.is_complex():
            raise ValueError(f"{name} must be real decision variables; got a complex tensor")
        values = values.detach().cpu().double().numpy()
    try:
        array = np.asarray(values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a 1-D array of real numbers; got {type(values)}") from err
    if np.iscomplexobj(array):
        raise ValueError(f"{name} must be real decision variables; got dtype {array.dtype}")
    if array.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per test image); got shape {array.shape}")
    if array.size < minimum:
        raise ValueError(f"{name} needs at least {minimum} value(s); got {array.size}")
    try:
        array = array.astype(np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must hold real numbers; got dtype {array.dtype}") from err
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ValueError(
            f"{name}[{bad[0]}] is {array[bad[0]]}; decision variables must be finite "
            f"({bad.size} non-finite value(s) in {name})"
        )
    return array


def _pair(t_absent, t_present, minimum: int = 1) -> tuple[np.ndarray, np.ndarray]:
    return (
        _decisions(t_absent, "t_absent", minimum=minimum),
        _decisions(t_present, "t_present", minimum=minimum),
    )


def empirical_auc(t_absent, t_present) -> float:
    """Mann–Whitney ``U/(mn)``: the fraction of (absent, present) pairs ranked correctly, ties ½.

    ``t_absent`` (m,) and ``t_present`` (n,) are the decision variables of the two classes (a
    larger t means "signal present"). Ranks make it O((m + n) log(m + n)).

    Example:
        >>> empirical_auc([0.0, 1.0, 2.0], [1.0, 3.0])
        0.75
    """
    x, y = _pair(t_absent, t_present)
    return float(_auc_along_last_axis(x, y))


def placement_values(t_absent, t_present) -> tuple[np.ndarray, np.ndarray]:
    """DeLong's structural components ``(V₁₀, V₀₁)`` by ranks (Sun & Xu 2014).

    ``V₁₀`` (n,): for each signal-present value the fraction of absent values below it (ties
    ½); ``V₀₁`` (m,): for each signal-absent value the fraction of present values above it.
    Each averages to the empirical AUC.
    """
    x, y = _pair(t_absent, t_present)
    return _placements(x, y)[1:]


def _placements(x: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(Â, V₁₀, V₀₁)`` from the pooled ranks and the ranks within each class."""
    from scipy import stats  # imported where used: slow to load

    m, n = x.size, y.size
    pooled = stats.rankdata(np.concatenate([x, y]))
    auc = float((pooled[m:].sum() - n * (n + 1) / 2) / (m * n))
    v10 = (pooled[m:] - stats.rankdata(y)) / m
    v01 = 1.0 - (pooled[:m] - stats.rankdata(x)) / n
    return auc, v10, v01


def _degenerate(v10: np.ndarray, v01: np.ndarray) -> bool:
    """Whether DeLong's variance is zero: every placement alike (separation or all tied)."""
    return bool(np.ptp(v10) == 0.0 and np.ptp(v01) == 0.0)


def _pairs_bound(auc: float, m: int, n: int, level: float) -> tuple[float, float]:
    """The interval where all ``min(m, n)`` disjoint pairs compare alike (module docstring)."""
    q = ((1.0 - level) / 2.0) ** (1.0 / min(m, n))
    if auc == 1.0:
        return q, 1.0
    if auc == 0.0:
        return 0.0, 1.0 - q
    return q / 2.0, 1.0 - q / 2.0  # all tied, auc = ½


def delong_interval(
    t_absent, t_present, level: float = 0.95, *, scale: str = "logit"
) -> tuple[float, float, float]:
    """DeLong's interval for the AUC: ``(low, high, standard error)``.

    ``Var(Â) = S₁₀/n + S₀₁/m`` from the placement values (:func:`placement_values`). The
    interval is ``expit(logit Â ± z·SE/(Â(1 − Â)))`` (``scale="logit"``, the default), or
    ``Â ± z·SE`` clipped to [0, 1] (``scale="auc"``, which undercovers near AUC = 1), with
    ``z = Φ⁻¹((1 + level)/2)``. Needs at least 2 values per class.

    At perfect separation or when every value is tied the variance is 0: the interval is then
    the distribution-free bound from ``min(m, n)`` disjoint pairs (``[q, 1]`` at Â = 1,
    ``[0, 1 − q]`` at Â = 0, ``[q/2, 1 − q/2]`` all tied, ``q = ((1 − level)/2)^(1/min(m, n))``,
    module docstring) and the standard error NaN.
    """
    level = _check_level(level)
    if scale not in DELONG_SCALES:
        raise ValueError(f"scale must be one of {DELONG_SCALES}; got {scale!r}")
    x, y = _pair(t_absent, t_present, minimum=2)
    return _delong(*_placements(x, y), level, scale)


def _delong(auc, v10, v01, level, scale="logit") -> tuple[float, float, float]:
    n, m = v10.size, v01.size
    if _degenerate(v10, v01):
        return (*_pairs_bound(auc, m, n, level), math.nan)
    se = math.sqrt(np.var(v10, ddof=1) / n + np.var(v01, ddof=1) / m)
    z = special.ndtri((1.0 + level) / 2.0)
    if scale == "auc":
        return float(max(0.0, auc - z * se)), float(min(1.0, auc + z * se)), se
    centre, half = special.logit(auc), z * se / (auc * (1.0 - auc))
    return float(special.expit(centre - half)), float(special.expit(centre + half)), se


def _auc_along_last_axis(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mann–Whitney ``U/(mn)`` of each row of ``x`` (..., m) against the same row of ``y``
    (..., n), from the pooled midranks (exact: rank sums are half-integers)."""
    from scipy import stats  # imported where used: slow to load

    x, y = np.moveaxis(x, axis, -1), np.moveaxis(y, axis, -1)
    lead = np.broadcast_shapes(x.shape[:-1], y.shape[:-1])
    m, n = x.shape[-1], y.shape[-1]
    pooled = np.concatenate(
        [np.broadcast_to(x, (*lead, m)), np.broadcast_to(y, (*lead, n))], axis=-1
    )
    ranks = stats.rankdata(pooled, axis=-1)
    return (ranks[..., m:].sum(axis=-1) - n * (n + 1) / 2) / (m * n)


def _bootstrap_method(n_resamples, method) -> str:
    """Check the bootstrap options; returns scipy's spelling of ``method``."""
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)):
        raise ValueError(f"n_resamples must be an integer >= 1; got {n_resamples!r}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1; got {n_resamples}")
    methods = {name.lower(): name for name in BOOTSTRAP_METHODS}
    if not isinstance(method, str) or method.lower() not in methods:
        raise ValueError(f"method must be one of {BOOTSTRAP_METHODS}; got {method!r}")
    return methods[method.lower()]


class _ResampleAUC:
    """The AUC of resamples given as indices into the sorted classes: a vectorized statistic.

    ``scipy.stats.bootstrap`` resamples the indices ``0 … m − 1`` and ``0 … n − 1``; a resample
    is then the multiplicities ``cᵢ`` of the absent and ``dⱼ`` of the present values, and
    ``U* = Σⱼ dⱼ (C(< yⱼ) + C(≤ yⱼ))/2`` with ``C`` the cumulative counts of the sorted absent
    values, O(m + n) per resample instead of a sort (integers, so exact).
    :func:`_auc_along_last_axis` of the resampled values is the reference.
    """

    def __init__(self, x_sorted: np.ndarray, y_sorted: np.ndarray) -> None:
        self.m, self.n = x_sorted.size, y_sorted.size
        self.below = np.searchsorted(x_sorted, y_sorted, side="left")
        self.not_above = np.searchsorted(x_sorted, y_sorted, side="right")

    @staticmethod
    def _counts(indices: np.ndarray, size: int) -> np.ndarray:
        """Multiplicities (..., size) of each index in every row of ``indices`` (..., k)."""
        lead, k = indices.shape[:-1], indices.shape[-1]
        rows = int(np.prod(lead, dtype=np.int64))
        flat = indices.reshape(rows, k).astype(np.intp) + size * np.arange(rows)[:, None]
        return np.bincount(flat.ravel(), minlength=rows * size).reshape(*lead, size)

    def __call__(self, ix: np.ndarray, iy: np.ndarray, axis: int = -1) -> np.ndarray:
        ix, iy = np.moveaxis(ix, axis, -1), np.moveaxis(iy, axis, -1)
        cx, cy = self._counts(ix, self.m), self._counts(iy, self.n)
        cumulative = np.concatenate([np.zeros((*cx.shape[:-1], 1)), np.cumsum(cx, -1)], -1)
        pairs = (cumulative[..., self.below] + cumulative[..., self.not_above]) / 2
        return (cy * pairs).sum(-1) / (ix.shape[-1] * iy.shape[-1])


def bootstrap_auc_interval(
    t_absent,
    t_present,
    level: float = 0.95,
    *,
    n_resamples: int = 2000,
    seed: int = 0,
    method: str = "BCa",
) -> tuple[float, float]:
    """Bootstrap interval for the AUC by ``scipy.stats.bootstrap``: ``(low, high)``.

    The absent and present values are resampled independently (stratified by class, m and n
    kept), ``n_resamples`` times from ``numpy.random.default_rng(seed)``, so a seed gives the
    same interval every time. ``method`` is scipy's: ``"BCa"`` (default), ``"percentile"`` or
    ``"basic"``. A resample costs O(m + n) (:class:`_ResampleAUC`); BCa adds scipy's jackknife
    of m + n leave-one-out AUCs, O((m + n)²): above ~10⁴ values ``"percentile"`` is much
    faster, and the two then agree closely. At perfect separation or all values tied every
    resample gives the same AUC; the interval is then DeLong's fallback bound
    (:func:`delong_interval`). Needs at least 2 values per class.
    """
    from scipy import stats  # imported where used: slow to load

    level = _check_level(level)
    method = _bootstrap_method(n_resamples, method)
    x, y = _pair(t_absent, t_present, minimum=2)
    auc, v10, v01 = _placements(x, y)
    if _degenerate(v10, v01):
        return _pairs_bound(auc, x.size, y.size, level)
    rng = np.random.default_rng(seed)
    # scipy >= 1.15 names the generator ``rng``; older releases ``random_state``
    seeding = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"
    x.sort()
    y.sort()
    result = stats.bootstrap(
        (np.arange(x.size), np.arange(y.size)),
        _ResampleAUC(x, y),
        n_resamples=n_resamples,
        batch=max(1, _BOOTSTRAP_BATCH_BYTES // (64 * (x.size + y.size))),
        vectorized=True,
        paired=False,
        axis=-1,
        confidence_level=level,
        method=method,
        **{seeding: rng},
    )
    interval = result.confidence_interval
    return float(interval.low), float(interval.high)


def roc_curve(t_absent, t_present) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The empirical ROC: ``(fpr, tpr, thresholds)``, float64 arrays of length k + 1.

    ``thresholds`` are ``+inf`` then the k distinct pooled values in decreasing order; a test
    image is called "present" when ``t >= threshold``, so the curve runs from (0, 0) to
    (1, 1). Values tied across the classes move both fractions at once (a diagonal segment),
    which makes the trapezoidal area ``numpy.trapezoid(tpr, fpr)`` the Mann–Whitney AUC.
    """
    x, y = _pair(t_absent, t_present)
    thresholds = np.concatenate([[np.inf], np.unique(np.concatenate([x, y]))[::-1]])
    x.sort()
    y.sort()
    fpr = (x.size - np.searchsorted(x, thresholds, side="left")) / x.size
    tpr = (y.size - np.searchsorted(y, thresholds, side="left")) / y.size
    return fpr, tpr, thresholds


def decision_snr(t_absent, t_present) -> float:
    """``(ȳ − x̄)/sqrt((s₀² + s₁²)/2)``: the SNR of the decision variables (s² with ddof = 1).

    For Gaussian decision variables of equal variance ``Φ(SNR/√2)`` is the AUC. The values are
    shifted by their pooled median first, so an offset much larger than their spread (1e12 +
    small values) costs no digits. Constant classes give ``±inf``, or 0 when they are equal.
    Needs at least 2 values per class.
    """
    x, y = _pair(t_absent, t_present, minimum=2)
    shift = np.median(np.concatenate([x, y]))
    x, y = x - shift, y - shift
    difference = y.mean() - x.mean()
    spread = math.sqrt((np.var(x, ddof=1) + np.var(y, ddof=1)) / 2.0)
    if spread == 0.0:
        return 0.0 if difference == 0.0 else math.copysign(math.inf, difference)
    return float(difference / spread)


@dataclass(frozen=True, kw_only=True)
class AUCResult:
    """Empirical AUC of a set of decision variables, its interval and the SNR-based AUC.

    ``auc`` is the Mann–Whitney AUC, ``ci_low``/``ci_high`` its interval at ``level`` and
    ``se`` DeLong's standard error (NaN for a bootstrap interval and where the fallback bound
    applies), ``interval`` the method that made the interval: ``"delong"`` (logit scale),
    ``"bootstrap-BCa"`` / ``"bootstrap-percentile"`` / ``"bootstrap-basic"``, or
    ``"pairs-bound"`` (perfect separation or all tied, :func:`delong_interval`). ``snr_test``
    is :func:`decision_snr` of these (test) decision variables and ``auc_from_snr_test`` =
    ``Φ(snr_test/√2)``, the AUC a Gaussian decision variable of that SNR would have. The
    ``_test`` names keep them apart from the training estimate ``snr`` and its
    ``auc_from_snr`` in ``/snr`` (docs/design.md, Results file).
    """

    auc: float
    ci_low: float
    ci_high: float
    se: float
    interval: str
    level: float
    n_absent: int
    n_present: int
    snr_test: float
    auc_from_snr_test: float

    def attrs(self) -> dict:
        """The fields as a dict for HDF5 attributes (all are scalars)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def summarize_decisions(
    t_absent,
    t_present,
    *,
    level: float = 0.95,
    interval: str = "delong",
    seed: int = 0,
    n_resamples: int = 2000,
    method: str = "BCa",
) -> AUCResult:
    """Empirical AUC with a DeLong (default) or bootstrap interval, beside the decision
    variables' SNR ``snr_test`` and ``Φ(snr_test/√2)`` (:class:`AUCResult`).

    ``t_absent`` (m,), ``t_present`` (n,): decision variables, at least 2 per class.
    ``seed``, ``n_resamples`` and ``method`` go to :func:`bootstrap_auc_interval`.
    """
    level = _check_level(level)
    if interval not in INTERVALS:
        raise ValueError(f"interval must be one of {INTERVALS}; got {interval!r}")
    if interval == "bootstrap":
        method = _bootstrap_method(n_resamples, method)
    x, y = _pair(t_absent, t_present, minimum=2)
    auc, v10, v01 = _placements(x, y)
    degenerate = _degenerate(v10, v01)
    if interval == "delong":
        low, high, se = _delong(auc, v10, v01, level)
        name = "delong"
    else:
        low, high = bootstrap_auc_interval(
            x, y, level, n_resamples=n_resamples, seed=seed, method=method
        )
        se = math.nan
        name = f"bootstrap-{method}"
    snr = decision_snr(x, y)
    return AUCResult(
        auc=auc,
        ci_low=float(low),
        ci_high=float(high),
        se=float(se),
        interval="pairs-bound" if degenerate else name,
        level=level,
        n_absent=int(x.size),
        n_present=int(y.size),
        snr_test=snr,
        auc_from_snr_test=float(auc_from_snr(snr)),
    )


def plot_roc(ax, fpr, tpr, *, auc: float | None = None, ci=None, label: str | None = None):
    """Draw an ROC curve on the matplotlib axes ``ax``; returns the curve's ``Line2D``.

    The points are joined by straight lines (the trapezoids whose area is the AUC), beside the
    chance diagonal, on square axes labelled false-/true-positive fraction. The legend entry is
    ``label`` followed by ``AUC = 0.912 [0.881, 0.938]`` when ``auc`` (and ``ci``, a
    ``(low, high)`` pair) are given.
    """
    fpr, tpr = np.asarray(fpr, dtype=np.float64), np.asarray(tpr, dtype=np.float64)
    if fpr.ndim != 1 or fpr.shape != tpr.shape or fpr.size < 2:
        raise ValueError(
            f"fpr and tpr must be 1-D of one length >= 2; got {fpr.shape} and {tpr.shape}"
        )
    if ci is not None and len(ci) != 2:
        raise ValueError(f"ci must be a (low, high) pair; got {ci!r}")
    parts = [label] if label else []
    if auc is not None:
        text = f"AUC = {auc:.3f}"
        if ci is not None:
            text += f" [{ci[0]:.3f}, {ci[1]:.3f}]"
        parts.append(text)
    (curve,) = ax.plot(fpr, tpr, label=", ".join(parts) if parts else None)
    roc_axes(ax)
    ax.legend(loc="lower right", fontsize=8)
    return curve


def roc_axes(ax) -> None:
    """The frame of an ROC plot: the chance diagonal (last in the legend once the curves are
    drawn), the unit square and its axis labels."""
    ax.plot([0, 1], [0, 1], linestyle="--", color="0.6", linewidth=0.8, label="chance")
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.0)
    ax.set_aspect("equal")
    ax.set_xlabel("false-positive fraction")
    ax.set_ylabel("true-positive fraction")

"""Paired comparisons of two modalities on the same cases, and repeated train/test splits.

Paired ΔAUC (DeLong, DeLong & Clarke-Pearson 1988). Two modalities a and b read the same m
signal-absent cases ``x`` and n signal-present cases ``y``, in the same order. Each modality
has its empirical AUC ``Âₖ = (1/mn) Σᵢ Σⱼ ψ(xᵢᵏ, yⱼᵏ)`` (``ψ = 1`` if ``y > x``, ``½`` if tied,
``0`` otherwise) and its structural components (placement values, :func:`.roc.placement_values`)
``V₁₀ᵏ(yⱼ) = (1/m) Σᵢ ψ(xᵢᵏ, yⱼᵏ)``, one per present case, and ``V₀₁ᵏ(xᵢ) = (1/n) Σⱼ ψ(xᵢᵏ, yⱼᵏ)``,
one per absent case. Because the cases are shared, the components of a and b are paired, and
the covariance matrix of ``(Â_a, Â_b)`` is

    S = S₁₀/n + S₀₁/m,   (S₁₀)_kl = 1/(n − 1) Σⱼ (V₁₀ᵏ(yⱼ) − Âₖ)(V₁₀ˡ(yⱼ) − Âₗ),
                         (S₀₁)_kl = 1/(m − 1) Σᵢ (V₀₁ᵏ(xᵢ) − Âₖ)(V₀₁ˡ(xᵢ) − Âₗ)

(DeLong et al. write ``S₁₀/m + S₀₁/n`` with m counting the diseased cases; here, as in
:mod:`.roc`, m counts the signal-absent and n the signal-present ones). The difference
``Δ = Â_a − Â_b`` has ``Var(Δ) = S_aa + S_bb − 2 S_ab``; the Wald interval is
``Δ ± z·SE`` with ``z = Φ⁻¹((1 + level)/2)`` (not clipped to [−1, 1]) and the two-sided p-value
of ``H₀: AUC_a = AUC_b`` is ``2 Φ(−|Δ|/SE)``.

Degenerate pairs. ``Var(Δ) = 0`` exactly when the paired differences of the components,
``V₁₀ᵃ − V₁₀ᵇ`` and ``V₀₁ᵃ − V₀₁ᵇ``, are each constant: the two modalities rank every pair of
cases alike (for instance b a monotone transform of a, or both perfectly separated), or each is
degenerate on its own (perfectly separated, inverted, or all tied). There Δ is exact, ``se = 0``,
the interval is ``[Δ, Δ]`` and the p-value is 1.0 when Δ = 0 and 0.0 otherwise; the result says
``degenerate=True``. The correlation of ``Â_a`` and ``Â_b`` is NaN when either variance is 0.

Repeated splits (Nadeau & Bengio 2003). K random train/test splits of the same N images give K
values ``θ₁ … θ_K`` of a test figure of merit (AUC, SNR) of a template trained on ``n_train``
images and tested on the other ``n_test``. Their mean estimates ``μ``, the expected test
performance of a template trained on ``n_train`` images from the population, but the splits
overlap, so the θₖ are positively correlated and ``S²/K`` (the naive t interval) is too small.
The "corrected resampled t" statistic of Nadeau & Bengio (2003) replaces it by

    Var(θ̄) ≈ (1/K + n_test/n_train) · S²,   θ̄ ± t_{K−1, (1+level)/2} · SE,

with ``S²`` the sample variance of the θₖ (ddof = 1): the term ``n_test/n_train`` stands for
the correlation ``ρ ≈ n_test/N`` of two splits' values. It is a heuristic, not an exact
interval; tests/test_stats_paired.py measures its coverage by simulation.

References: E. R. DeLong, D. M. DeLong, D. L. Clarke-Pearson, Biometrics 44:837 (1988);
C. Nadeau, Y. Bengio, Machine Learning 52:239 (2003). The equations are in
docs/design.md, Paired comparisons and repeated splits.

Example:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> common = rng.normal(size=(2, 100))  # what both modalities see of each case
    >>> xa, ya = common[0] + rng.normal(size=100), common[1] + rng.normal(size=100) + 1.5
    >>> xb, yb = common[0] + rng.normal(size=100), common[1] + rng.normal(size=100) + 1.0
    >>> r = delong_difference(xa, ya, xb, yb)
    >>> r["ci_low"] < r["delta"] < r["ci_high"], r["correlation"] > 0
    (True, True)
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from .intervals import _check_level
from .roc import _decisions, _degenerate, _placements

__all__ = [
    "delong_difference",
    "delong_pairs",
    "influence_correlation",
    "paired_snr_difference",
    "repeated_split_interval",
]

_EXACT = 1e-12  # placements are multiples of 1/(2m), 1/(2n): any real spread is far above this


class _Components:
    """One modality's decision variables, empirical AUC and structural components."""

    def __init__(self, t_absent, t_present, names: tuple[str, str]) -> None:
        self.x = _decisions(t_absent, names[0], minimum=2)
        self.y = _decisions(t_present, names[1], minimum=2)
        self.auc, self.v10, self.v01 = _placements(self.x, self.y)


def _same_cases(first: _Components, other: _Components, names: tuple[str, str, str, str]):
    """ValueError unless ``other`` holds as many cases of each class as ``first``."""
    for mine, theirs, name, reference in (
        (other.x, first.x, names[2], names[0]),
        (other.y, first.y, names[3], names[1]),
    ):
        if mine.size != theirs.size:
            raise ValueError(
                f"{name} has {mine.size} values but {reference} has {theirs.size}; a paired "
                "comparison needs the same cases, in the same order, in both modalities"
            )


def _difference(a: _Components, b: _Components, level: float) -> dict:
    """The paired DeLong comparison of two modalities' components (module docstring)."""
    from scipy import stats  # imported where used: slow to load

    m, n = a.v01.size, a.v10.size
    d10, d01 = a.v10 - b.v10, a.v01 - b.v01
    delta = a.auc - b.auc
    s10 = np.cov(np.stack([a.v10, b.v10]), ddof=1)
    s01 = np.cov(np.stack([a.v01, b.v01]), ddof=1)
    s = s10 / n + s01 / m
    var_a, var_b = float(s[0, 0]), float(s[1, 1])
    degenerate = bool(np.ptp(d10) <= _EXACT and np.ptp(d01) <= _EXACT)
    # Var(Δ) as the variance of the paired differences: the same as S_aa + S_bb − 2 S_ab, but
    # without the cancellation of two nearly equal variances
    var = 0.0 if degenerate else float(np.var(d10, ddof=1) / n + np.var(d01, ddof=1) / m)
    se = math.sqrt(max(var, 0.0))
    either = _degenerate(a.v10, a.v01) or _degenerate(b.v10, b.v01)  # a variance exactly 0
    correlation = math.nan if either else float(s[0, 1] / math.sqrt(var_a * var_b))
    if degenerate or se == 0.0:
        low = high = delta
        p_value = 1.0 if delta == 0.0 else 0.0
    else:
        z = float(stats.norm.ppf((1.0 + level) / 2.0))
        low, high = delta - z * se, delta + z * se
        p_value = float(2.0 * stats.norm.sf(abs(delta) / se))
    return {
        "delta": float(delta),
        "se": se,
        "ci_low": float(low),
        "ci_high": float(high),
        "p_value": p_value,
        "auc_a": float(a.auc),
        "auc_b": float(b.auc),
        "se_a": 0.0 if _degenerate(a.v10, a.v01) else math.sqrt(max(var_a, 0.0)),
        "se_b": 0.0 if _degenerate(b.v10, b.v01) else math.sqrt(max(var_b, 0.0)),
        "correlation": correlation,
        "level": level,
        "n_absent": int(m),
        "n_present": int(n),
        "degenerate": degenerate or se == 0.0,
    }


def delong_difference(
    t_absent_a, t_present_a, t_absent_b, t_present_b, *, level: float = 0.95
) -> dict:
    """Paired ΔAUC = AUC_a − AUC_b of two modalities on the same cases, by DeLong et al. (1988).

    ``t_absent_a``, ``t_absent_b`` (m,) and ``t_present_a``, ``t_present_b`` (n,) are the
    decision variables of modalities a and b for the same m signal-absent and n signal-present
    cases in the same order (at least 2 per class; NumPy, torch or lists). The covariance of
    ``(Â_a, Â_b)`` is ``S = S₁₀/n + S₀₁/m`` from the paired structural components (module
    docstring), ``SE = sqrt(S_aa + S_bb − 2 S_ab)``.

    Returns a dict: ``delta`` (Â_a − Â_b), ``se``, ``ci_low``/``ci_high`` (the Wald interval
    ``Δ ± z·SE`` at ``level``), ``p_value`` (two-sided, ``2Φ(−|Δ|/SE)``), ``auc_a``, ``auc_b``,
    their DeLong standard errors ``se_a``, ``se_b`` and ``correlation``, and ``level``,
    ``n_absent``, ``n_present``, ``degenerate``. Where ``Var(Δ) = 0`` (the modalities rank every
    pair alike, or each is perfectly separated or all tied), ``degenerate`` is True, ``se`` 0,
    the interval ``[Δ, Δ]`` and ``p_value`` 1.0 if Δ = 0 else 0.0. ``correlation`` is NaN when
    either modality's variance is 0.

    Raises ValueError for non-finite or non-1-D values, fewer than 2 per class, or modalities
    of different lengths (naming the argument).

    Example:
        >>> r = delong_difference([0, 1, 2, 3], [2, 4, 5, 6], [0, 1, 2, 3], [1, 2, 5, 6])
        >>> round(r["delta"], 4), round(r["auc_a"], 4), round(r["auc_b"], 4)
        (0.1562, 0.9062, 0.75)
    """
    level = _check_level(level)
    names = ("t_absent_a", "t_present_a", "t_absent_b", "t_present_b")
    a = _Components(t_absent_a, t_present_a, names[:2])
    b = _Components(t_absent_b, t_present_b, names[2:])
    _same_cases(a, b, names)
    return _difference(a, b, level)


def delong_pairs(decisions: Mapping, *, level: float = 0.95) -> dict:
    """:func:`delong_difference` for every pair of k ≥ 2 modalities on the same cases.

    ``decisions`` maps each modality's name to its ``(t_absent, t_present)`` decision
    variables, all for the same cases in the same order. Returns a dict keyed by ``(a, b)``,
    each pair once with ``a`` before ``b`` in the order of ``decisions``, of the dicts that
    :func:`delong_difference` returns for ``Δ = AUC_a − AUC_b``. Each modality's components
    are computed once. The intervals are per pair, not adjusted for the k(k − 1)/2 comparisons.

    Example:
        >>> pairs = delong_pairs({"fbp": ([0, 1, 2], [1, 3, 4]), "ir": ([0, 1, 2], [2, 3, 4]),
        ...                       "dl": ([0, 1, 2], [0, 1, 4])})
        >>> list(pairs)
        [('fbp', 'ir'), ('fbp', 'dl'), ('ir', 'dl')]
    """
    level = _check_level(level)
    if not isinstance(decisions, Mapping):
        raise ValueError(
            "decisions must be a dict {modality: (t_absent, t_present)}; "
            f"got {type(decisions).__name__}"
        )
    if len(decisions) < 2:
        raise ValueError(f"decisions needs at least 2 modalities to compare; got {len(decisions)}")
    components = {}
    for name, pair in decisions.items():
        if isinstance(pair, (str, bytes)) or not hasattr(pair, "__len__") or len(pair) != 2:
            raise ValueError(
                f"decisions[{name!r}] must be a (t_absent, t_present) pair; "
                f"got {type(pair).__name__}"
            )
        label = f"decisions[{name!r}]"
        components[name] = _Components(pair[0], pair[1], (f"{label}[0]", f"{label}[1]"))
    names = list(components)
    first = components[names[0]]
    for name in names[1:]:
        _same_cases(
            first,
            components[name],
            (
                f"decisions[{names[0]!r}][0]",
                f"decisions[{names[0]!r}][1]",
                f"decisions[{name!r}][0]",
                f"decisions[{name!r}][1]",
            ),
        )
    return {
        (a, b): _difference(components[a], components[b], level)
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    }


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1 (a number of images); got {value!r}")
    return int(value)


def repeated_split_interval(values, *, n_train: int, n_test: int, level: float = 0.95) -> dict:
    """Mean, SD and the corrected resampled t interval of K repeated-split figures of merit.

    ``values`` (K,), K ≥ 2: one test figure of merit (AUC, SNR) per random train/test split
    of the same images, each split training on ``n_train`` images and testing on ``n_test``
    others (counted over both classes together; with the same fraction of each class in every
    split, per-class counts give the same ratio). The splits overlap, so the interval uses the
    variance of Nadeau & Bengio (2003), ``(1/K + n_test/n_train)·S²``, with t quantiles of
    K − 1 degrees of freedom (module docstring); ``S²/K`` alone would be too narrow.

    Returns a dict: ``mean``; ``sd``, the SD across splits (ddof = 1, what LCD_CT's
    ``run_study`` reports); ``se = sqrt((1/K + n_test/n_train)·S²)``; ``ci_low``/``ci_high``
    ``= mean ∓ t_{K−1}·se``; ``n_splits``, ``n_train``, ``n_test``, ``level`` and ``method``
    (``"corrected-resampled-t"``). Equal values give ``sd = se = 0`` and ``[mean, mean]``.

    Example:
        >>> r = repeated_split_interval([0.80, 0.82, 0.79, 0.83, 0.81], n_train=100, n_test=100)
        >>> round(r["mean"], 3), round(r["se"] / r["sd"], 4)  # sqrt(1/5 + 1)
        (0.81, 1.0954)
    """
    from scipy import stats  # imported where used: slow to load

    level = _check_level(level)
    theta = _decisions(values, "values", minimum=2)
    n_train, n_test = _count(n_train, "n_train"), _count(n_test, "n_test")
    k = theta.size
    offset = theta - theta[0]  # about one of the values: equal values give sd = 0 exactly
    mean = float(theta[0] + offset.mean())
    sd = float(np.std(offset, ddof=1))
    se = math.sqrt(1.0 / k + n_test / n_train) * sd
    t = float(stats.t.ppf((1.0 + level) / 2.0, k - 1))
    return {
        "mean": mean,
        "sd": sd,
        "se": se,
        "ci_low": mean - t * se,
        "ci_high": mean + t * se,
        "n_splits": int(k),
        "n_train": n_train,
        "n_test": n_test,
        "level": level,
        "method": "corrected-resampled-t",
    }


def influence_correlation(values_a, values_b, counts) -> float:
    """The correlation of two estimates from the same images, from the relative influence
    values φ = ψ/T of each sampled image of each class (:func:`.influence_per_image`):
    ``ρ = Σ_c n_c·mean(φ_a φ_b) / sqrt(Σ_c n_c·mean(φ_a²) · Σ_c n_c·mean(φ_b²))``
    (docs/design.md, Paired gain intervals).

    ``values_a``, ``values_b``: one array per class (``None`` for a class the estimate does
    not depend on, e.g. the signal-present images of a known-Δ estimate from the absent ones);
    ``counts``: the images per class of the estimates. NaN where a moment is zero."""
    pairs = [
        (np.asarray(a, float), np.asarray(b, float), n)
        for a, b, n in zip(values_a, values_b, counts)
        if a is not None and b is not None
    ]
    if not pairs or any(a.shape != b.shape for a, b, _ in pairs):
        raise ValueError("values_a and values_b must hold the same sampled images of each class")

    def moment(left: int, right: int) -> float:
        return sum(n * float(np.mean(pair[left] * pair[right])) for *pair, n in pairs)

    denominator = moment(0, 0) * moment(1, 1)
    return moment(0, 1) / math.sqrt(denominator) if denominator > 0 else math.nan


def paired_snr_difference(
    a: Mapping, b: Mapping, correlation: float, *, level: float = 0.95
) -> dict:
    """ΔSNR = SNR_a − SNR_b of two estimates from the same images, with a Wald interval.

    ``a``, ``b``: the ``/snr`` attributes of each (``snr`` and its valid interval ``ci_low``,
    ``ci_high`` at ``level``); each SE is the interval's half-width over z (the interval of
    :func:`.with_interval`, asymmetric to second order only). ``correlation``: ρ of the two
    estimates (:func:`influence_correlation`). ``Var(ΔSNR) = se_a² + se_b² − 2ρ·se_a·se_b``;
    returns ``delta``, ``se``, ``ci_low``, ``ci_high``, ``p_value`` (two-sided, H₀: equal
    SNR), ``correlation`` and ``level``."""
    from scipy import stats  # imported where used: slow to load

    level = _check_level(level)
    z = float(stats.norm.ppf((1.0 + level) / 2.0))
    se_a = (float(a["ci_high"]) - float(a["ci_low"])) / (2 * z)
    se_b = (float(b["ci_high"]) - float(b["ci_low"])) / (2 * z)
    rho = float(correlation) if math.isfinite(correlation) else 0.0
    se = math.sqrt(max(se_a**2 + se_b**2 - 2 * rho * se_a * se_b, 0.0))
    delta = float(a["snr"]) - float(b["snr"])
    p_value = float(2 * stats.norm.sf(abs(delta) / se)) if se > 0 else float(delta == 0)
    return {
        "delta": delta, "se": se, "ci_low": delta - z * se, "ci_high": delta + z * se,
        "p_value": p_value, "correlation": float(correlation), "level": level,
    }  # fmt: skip

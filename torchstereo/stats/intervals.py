"""Bias constants, exact confidence intervals and figures of merit derived from the SNR.

Sources (docs/design.md, Statistics 2–4): Wunderlich & Noo, IEEE TNS 60:182 (2013) for a known mean
difference; Wunderlich, Noo, Gallas & Heilbrun, IEEE TMI 34:1101 (2015) for unknown means.
Gamma functions never appear directly (they overflow at the paper's N = 60,000): ratios go
through ``scipy.special.poch`` (Γ(a + 1/2)/Γ(a)) or ``betaln``.

The noncentral-F CDF (:func:`ncf_cdf`) is scipy's ``ncfdtr`` (Boost's Poisson-weighted
series) where λ is small against the denominator degrees of freedom, and a Gauss quadrature of
an exact representation where λ is large, there the series costs O(√λ) terms and returns NaN
across the transition above λ ≈ 1e10 (docs/design.md, Statistics 3).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from scipy import special  # linalg and optimize: imported where used, slow to load

__all__ = [
    "gamma_unbiased",
    "gamma2",
    "chi2_interval",
    "chi2_interval_rootfind",
    "ncf_cdf",
    "ncf_interval",
    "auc_from_snr",
    "mafc_percent_correct",
]


def _check_level(level: float) -> float:
    level = float(level)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1); got {level}")
    return level


def gamma_unbiased(k: int, r: int) -> float:
    """``γ(k, r) = sqrt(2/k)·Γ((k − r + 1)/2)/Γ((k − r)/2)``: E[γ·sqrt(T)] = SNR.

    For ``k·S ~ Wishart_r(k, K)`` and ``T = Δᵀ S⁺ Δ``, ``k·SNR²/T ~ χ²(k − r + 1)``; γ is the
    reciprocal of E[sqrt(T)]/SNR. Requires ``k − r > 0``.
    """
    if r < 1 or k - r <= 0:
        raise ValueError(f"gamma needs rank r >= 1 and k - r > 0; got k = {k}, r = {r}")
    # Γ(a + 1/2)/Γ(a) as the Pochhammer symbol (a)_{1/2}: accurate to round-off even at
    # a = 30,000, where a difference of gammaln values would lose five digits
    return math.sqrt(2.0 / k) * float(special.poch((k - r) / 2, 0.5))


def gamma2(n_images: int, p: int) -> float:
    """The paper's Eq. 23 exactly as printed: ``γ₂ = sqrt(2π/(N − 1)) / B((N − p − 1)/2, 1/2)``.

    ``N = n_images`` and ``p`` the number of pixels. Since ``B(a, 1/2) = sqrt(π)Γ(a)/Γ(a + 1/2)``
    this equals :func:`gamma_unbiased` ``(N − 1, p)``. The printed value 0.9653 (p = 2048) is
    reproduced by ``n_images = 30000`` — the images of *one* class, which is what a covariance
    from the signal-absent images alone uses (k = 30,000 − 1) — whereas the text's
    N = N_H1 + N_H2 = 60,000 gives 0.9828. Requires ``N − p − 1 > 0``.

    Example:
        >>> round(gamma2(30000, 2048), 4), round(gamma2(60000, 2048), 4)
        (0.9653, 0.9828)
    """
    if p < 1 or n_images - p - 1 <= 0:
        raise ValueError(
            f"gamma2 needs p >= 1 and n_images - p - 1 > 0 (n_images >= {p + 2}); "
            f"got n_images = {n_images}, p = {p}"
        )
    log = 0.5 * math.log(2.0 * math.pi / (n_images - 1)) - special.betaln(
        (n_images - p - 1) / 2, 0.5
    )
    return math.exp(log)


def chi2_interval(t: float, k: int, r: int, level: float = 0.95) -> tuple[float, float]:
    """Exact interval for a known mean difference: ``sqrt(T/k · χ²_ppf(α/2, 1 − α/2; k − r + 1))``.

    Pivot: ``k·SNR²/T ~ χ²(k − r + 1)`` (α = 1 − level).
    """
    level = _check_level(level)
    if k - r <= 0:
        raise ValueError(f"chi2 interval needs k - r > 0; got k = {k}, r = {r}")
    from scipy import stats  # imported where used: it takes as long to load as torch's ops

    alpha = 1.0 - level
    q = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], k - r + 1)
    low, high = np.sqrt(t / k * q)
    return float(low), float(high)


def chi2_interval_rootfind(t: float, k: int, r: int, level: float = 0.95) -> tuple[float, float]:
    """The same interval by test inversion (slow reference for :func:`chi2_interval`).

    For a true SNR s, ``P(T_s ≥ t) = chi2.cdf(k s²/t, k − r + 1)`` increases with s; the limits
    solve ``P = α/2`` (lower) and ``P = 1 − α/2`` (upper) with ``brentq``.
    """
    level = _check_level(level)
    if k - r <= 0:
        raise ValueError(f"chi2 interval needs k - r > 0; got k = {k}, r = {r}")
    if t <= 0:
        return 0.0, 0.0
    from scipy import optimize, stats

    alpha = 1.0 - level
    nu = k - r + 1

    def solve(target: float) -> float:
        f = lambda s: stats.chi2.cdf(k * s * s / t, nu) - target  # noqa: E731
        hi = math.sqrt(t)
        while f(hi) < 0:
            hi *= 2.0
        return optimize.brentq(f, 0.0, hi, xtol=1e-14 * hi, rtol=1e-15, maxiter=500)

    return solve(alpha / 2), solve(1 - alpha / 2)


#: The quadrature of :func:`ncf_cdf` is used from ``λ >= max(NCF_SWITCH_LAMBDA,
#: NCF_SWITCH_RATIO·d2)`` on, the series of ``scipy.special.ncfdtr`` below.
NCF_SWITCH_LAMBDA = 1000.0
NCF_SWITCH_RATIO = 1.0
_HERMITE_NODES = 64  # normal part: E over Z ~ N(0, 1) (the 44 of weight above 1e-18 are used)
_CHI2_NODES = 16  # central χ²(d1 − 1) part


@functools.lru_cache(maxsize=8)
def _normal_rule(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Hermite (probabilists') nodes and weights for E[g(Z)], Z ~ N(0, 1).

    Golub–Welsch on the Jacobi matrix of the Hermite polynomials He (zero diagonal,
    off-diagonal sqrt(k)); the weights are the squared first eigenvector components. Nodes of
    weight below 1e-18 are dropped (their sum bounds the error, the integrand lying in [0, 1]).
    """
    from scipy import linalg

    k = np.arange(1, nodes, dtype=np.float64)
    roots, vectors = linalg.eigh_tridiagonal(np.zeros(nodes), np.sqrt(k))
    weights = vectors[0] ** 2
    used = weights > 1e-18
    return roots[used], weights[used]


@functools.lru_cache(maxsize=64)
def _chi2_rule(dof: int, nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss nodes and weights for E[g(V)], V ~ χ²(dof): generalised Gauss–Laguerre in V/2.

    Golub–Welsch on the Jacobi matrix of the Laguerre polynomials L^(α), α = dof/2 − 1
    (diagonal 2k + α + 1, off-diagonal sqrt(k(k + α))); the weights are the squared first
    components of the eigenvectors, which sum to 1 (no Γ(α + 1), which overflows for large α).
    """
    if dof == 0:
        return np.zeros(1), np.ones(1)
    alpha = dof / 2.0 - 1.0
    k = np.arange(nodes, dtype=np.float64)
    diagonal = 2.0 * k + alpha + 1.0
    off = np.sqrt(k[1:] * (k[1:] + alpha))
    from scipy import linalg

    roots, vectors = linalg.eigh_tridiagonal(diagonal, off)
    return 2.0 * roots, vectors[0] ** 2


def _ncf_cdf_quadrature(x: float, d1: int, d2: int, lam: float) -> float:
    """P(F ≤ x) for ``F = (Q/d1)/(W/d2)``, ``Q = (Z + √λ)² + V`` (docs/design.md, Statistics 3).

    With Z ~ N(0, 1), V ~ χ²(d1 − 1) and W ~ χ²(d2) independent, Q ~ χ²(d1; λ) and

        P(F ≤ x) = E_{Z,V}[ P(W ≥ Q·d2/(d1·x)) ] = E_{Z,V}[ Γ̄(d2/2, Q·d2/(2·d1·x)) ],

    the regularised upper incomplete gamma Γ̄ carrying W exactly. Over Z the integrand changes on
    the scale sqrt(λ/(2·d2)) (≥ 0.7 where this is used) and over V on the scale λ·sqrt(2/d2),
    against a spread sqrt(2(d1 − 1)) (at most 3 times that scale for d1 <= 8192): both are
    smooth there, and the fixed Gauss rules over Z (64-point Gauss–Hermite) and V (16-point
    Gauss–Laguerre) agree with the series and with mpmath to about 1e-14.
    """
    z, wz = _normal_rule(_HERMITE_NODES)
    v, wv = _chi2_rule(d1 - 1, _CHI2_NODES)
    q = (math.sqrt(lam) + z)[:, None] ** 2 + v[None, :]
    values = special.gammaincc(d2 / 2.0, q * (d2 / (2.0 * d1 * x)))
    return float(min(1.0, max(0.0, wz @ values @ wv)))


def ncf_cdf(x: float, d1: int, d2: int, lam: float) -> float:
    """CDF of the noncentral F distribution ``F(d1, d2; λ)`` at ``x``, for λ from 0 to 1e14.

    ``scipy.special.ncfdtr`` below ``λ = max(NCF_SWITCH_LAMBDA, NCF_SWITCH_RATIO·d2)``; above,
    :func:`_ncf_cdf_quadrature`. Where Boost's series returns NaN in the far tails (a value
    below ~1e-150 or within that of 1), the side of the mean decides the value.
    """
    if x <= 0.0:
        return 0.0
    if lam >= max(NCF_SWITCH_LAMBDA, NCF_SWITCH_RATIO * d2):
        return _ncf_cdf_quadrature(x, d1, d2, lam)
    value = float(special.ncfdtr(d1, d2, lam, x))
    if math.isnan(value):
        centre = x * d1 * (d2 - 2) / d2 - d1  # the λ whose mean d2(d1 + λ)/(d1(d2 − 2)) is x
        return 0.0 if lam > centre else 1.0
    return value


def ncf_interval(
    t: float, n_absent: int, n_present: int, r: int, level: float = 0.95
) -> tuple[float, float]:
    """Unknown-means interval: invert the noncentral F in λ (docs/design.md, Unknown means).

    ``x = T·(N − r − 1)·m·n / (r·(N − 2)·N) ~ F(r, N − r − 1; λ)`` with ``λ = (mn/N)·SNR²``. With
    ``F(λ) =`` :func:`ncf_cdf` ``(x, r, N − r − 1, λ)`` (decreasing in λ) the limits solve
    ``F(λ_L) = 1 − α/2`` and ``F(λ_U) = α/2`` (λ = 0 when F(0) is already below the target);
    ``SNR = sqrt(λ·N/(mn))``. Requires ``m, n >= 1`` and ``N − r − 1 > 0``; valid from SNR 0 to
    beyond 1e4 at N up to 1e6.
    """
    level = _check_level(level)
    m, n = int(n_absent), int(n_present)
    total = m + n
    if m < 1 or n < 1 or r < 1 or total - r - 1 <= 0:
        raise ValueError(
            f"ncf interval needs m, n >= 1, r >= 1 and N - r - 1 > 0; got m = {m}, n = {n}, r = {r}"
        )
    t = float(t)
    if not (math.isfinite(t) and t >= 0.0):
        raise ValueError(f"ncf interval needs a finite T >= 0; got {t}")
    from scipy import optimize

    alpha = 1.0 - level
    d1, d2 = r, total - r - 1
    x = t * d2 * m * n / (r * (total - 2) * total)
    scale = total / (m * n)
    # where F(λ) falls from 1 to 0: λ ≈ x·d1·(d2 − 2)/d2 − d1 (E[F] = d2(d1 + λ)/(d1(d2 − 2)))
    # give or take the spread of the numerator χ²(d1, λ) and of the denominator χ²(d2)/d2
    centre = max(0.0, x * d1 * (d2 - 2) / d2 - d1)
    spread = math.sqrt(2.0 * (d1 + 2.0 * centre)) + x * d1 * math.sqrt(2.0 / d2) + 1.0

    def cdf(lam: float) -> float:
        return ncf_cdf(x, d1, d2, lam)

    f0 = cdf(0.0)

    def solve(target: float) -> float:
        if f0 <= target:
            return 0.0
        low, step = centre, spread
        while low > 0.0 and cdf(low) <= target:
            low, step = max(0.0, low - step), 2.0 * step
        high, step = centre + spread, spread
        while cdf(high) > target:
            high, step = high + step, 2.0 * step
        return optimize.brentq(
            lambda lam: cdf(lam) - target, low, high, xtol=1e-12 * high, rtol=1e-14
        )

    return math.sqrt(solve(1 - alpha / 2) * scale), math.sqrt(solve(alpha / 2) * scale)


def auc_from_snr(snr):
    """Area under the ROC curve (= 2AFC percent correct) of a Gaussian test statistic: Φ(SNR/√2).

    Accepts a float (returns a float), an array (returns an array) or a tensor (returns a tensor).
    """
    if isinstance(snr, torch.Tensor):
        return torch.special.ndtr(snr / math.sqrt(2.0))
    value = special.ndtr(np.asarray(snr, dtype=np.float64) / math.sqrt(2.0))
    return float(value) if np.ndim(value) == 0 else value


def mafc_percent_correct(snr: float, m: int) -> float:
    """M-alternative forced-choice proportion correct ``∫ φ(t − SNR)·Φ(t)^(M − 1) dt`` (0 … 1).

    The signal alternative's statistic is N(SNR, 1) and the M − 1 others N(0, 1), independent;
    the observer picks the largest. ``m = 2`` gives :func:`auc_from_snr`; SNR = 0 gives 1/M.
    """
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 2:
        raise ValueError(f"m must be an integer >= 2; got {m!r}")
    snr = float(snr)
    if not math.isfinite(snr):
        raise ValueError(f"snr must be finite; got {snr}")
    from scipy import integrate, stats

    def integrand(u: float) -> float:  # t = SNR + u, u ~ N(0, 1)
        return math.exp(stats.norm.logpdf(u) + (m - 1) * special.log_ndtr(u + snr))

    # φ(u) < 1e-55 beyond |u| = 16, far below the requested accuracy
    value, _ = integrate.quad(integrand, -16.0, 16.0, epsabs=1e-13, epsrel=1e-12, limit=200)
    return float(min(1.0, value))

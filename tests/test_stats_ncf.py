"""The noncentral-F CDF and the unknown-means interval against mpmath.

docs/design.md, Statistics 3.

The references are computed here, with mpmath, by methods other than the code's:

- ``_ncf_poisson``: the defining Poisson mixture ``Σ_j Pois(j; λ/2)·I_y(d1/2 + j, d2/2)`` with
  ``y = d1·x/(d1·x + d2)``, one regularised incomplete beta and its exact recurrence in j, for λ
  up to ~1e6;
- ``_ncf_normal``: for λ ≫ 1, the normal part Z of ``Q = (Z + √λ)² + V`` integrated in closed
  form, ``P(F ≤ x) = E_{W,V}[Φ(√(cW − V) − √λ) − Φ(−√(cW − V) − √λ)]`` with c = d1·x/d2, by
  Gauss–Legendre panels over W ~ χ²(d2), across the step of Φ, and over sqrt(V) ~ χ(d1 − 1)
  (the code instead integrates over Z and V with W in closed form).
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest

from torchstereo.stats import intervals, ncf_cdf, ncf_interval


def _betainc(a, b, y):
    """Regularised incomplete beta I_y(a, b) by its continued fraction (modified Lentz).

    The fraction converges fast for y < (a + 1)/(a + b + 2); above, I_y(a, b) = 1 − I_{1−y}(b, a).
    (mpmath's own betainc goes through a hypergeometric series that fails to converge for the
    large parameters needed here.)
    """
    if y > (a + 1) / (a + b + 2):
        return 1 - _betainc(b, a, 1 - y)
    tiny, tol = mpmath.mpf(10) ** (-3 * mpmath.mp.dps), mpmath.mpf(10) ** (-mpmath.mp.dps + 2)
    front = mpmath.exp(
        a * mpmath.log(y) + b * mpmath.log1p(-y) - mpmath.log(a) - mpmath.log(mpmath.beta(a, b))
    )
    c, d = mpmath.mpf(1), 1 - (a + b) * y / (a + 1)
    d = 1 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 100_000):
        for numerator in (
            m * (b - m) * y / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * y / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1 + numerator * d
            d = 1 / (d if abs(d) > tiny else tiny)
            c = 1 + numerator / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1) < tol:
            return front * h
    raise RuntimeError("continued fraction did not converge")


def _ncf_poisson(x: float, d1: int, d2: int, lam: float, dps: int = 40) -> float:
    with mpmath.workdps(dps):
        x, lam = mpmath.mpf(x), mpmath.mpf(lam)
        y = d1 * x / (d1 * x + d2)
        half = lam / 2
        spread = mpmath.sqrt(half)
        first = int(max(0, mpmath.floor(half - 40 * spread - 40)))
        last = int(mpmath.ceil(half + 40 * spread + 40))
        a, b = mpmath.mpf(d1) / 2 + first, mpmath.mpf(d2) / 2
        beta = _betainc(a, b, y)
        # I_y(a + 1, b) = I_y(a, b) − y^a (1 − y)^b / (a·B(a, b))
        step = mpmath.exp(
            a * mpmath.log(y) + b * mpmath.log1p(-y) - mpmath.log(a) - mpmath.log(mpmath.beta(a, b))
        )
        if lam == 0:
            return float(beta) if first == 0 else 0.0
        weight = mpmath.exp(-half + first * mpmath.log(half) - mpmath.loggamma(first + 1))
        total = mpmath.mpf(0)
        for j in range(first, last + 1):
            total += weight * beta
            beta -= step
            step *= y * (a + b) / (a + 1)
            a += 1
            weight *= half / (j + 1)
        return float(total)


def _panels(centre, half: float, pieces: int = 4, nodes: int = 24):
    """Gauss–Legendre nodes and weights (NumPy's) on ``pieces`` panels of [centre ± half]."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    edges = [centre - half + 2 * half * i / pieces for i in range(pieces + 1)]
    points, weights = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        points += [(a + b) / 2 + (b - a) / 2 * mpmath.mpf(float(u)) for u in x]
        weights += [(b - a) / 2 * mpmath.mpf(float(v)) for v in w]
    return points, weights


def _ncf_normal(x: float, d1: int, d2: int, lam: float, dps: int = 20) -> float:
    """For λ ≫ 1: E over V (as T = sqrt(V) ~ χ(d1 − 1)) and W of the closed form in Z."""
    with mpmath.workdps(dps):
        x, lam = mpmath.mpf(x), mpmath.mpf(lam)
        c, root = d1 * x / d2, mpmath.sqrt(lam)
        b = mpmath.mpf(d2) / 2
        log_norm_w = -b * mpmath.log(2) - mpmath.loggamma(b)

        def given_v(v):
            # Φ(√(cW − v) − √λ) steps at W = (λ + v)/c over δ = 2√λ/c; beyond ±12δ it is 0 or 1
            step, delta = (lam + v) / c, 2 * root / c
            low, high = max(v / c, step - 12 * delta), step + 12 * delta
            points, weights = _panels((low + high) / 2, (high - low) / 2)
            total = mpmath.gammainc(b, high / 2, mpmath.inf, regularized=True)  # P(W > high)
            for w, weight in zip(points, weights, strict=True):
                r = mpmath.sqrt(max(c * w - v, 0))
                density = mpmath.exp(log_norm_w + (b - 1) * mpmath.log(w) - w / 2)
                total += weight * density * (mpmath.ncdf(r - root) - mpmath.ncdf(-r - root))
            return total

        if d1 == 1:
            return float(given_v(mpmath.mpf(0)))
        k = mpmath.mpf(d1 - 1)
        log_norm_t = (1 - k / 2) * mpmath.log(2) - mpmath.loggamma(k / 2)
        mode = mpmath.sqrt(k - 1) if k > 1 else mpmath.mpf(0)
        low, high = max(mpmath.mpf(0), mode - 12), mode + 12
        points, weights = _panels((low + high) / 2, (high - low) / 2)
        total = mpmath.mpf(0)
        for t, weight in zip(points, weights, strict=True):
            density = mpmath.exp(log_norm_t + (k - 1) * mpmath.log(t) - t * t / 2)
            total += weight * density * given_v(t * t)
        return float(total)


def _transition_x(d1: int, d2: int, lam: float, z: float) -> float:
    """An x at which F(x) is near Φ(z): the mean of F plus z of its (normal-approximate) SDs."""
    mean = d2 * (d1 + lam) / (d1 * (d2 - 2))
    sd = math.sqrt(2 * (d1 + 2 * lam)) / d1 + mean * math.sqrt(2 / d2)
    return max(mean + z * sd * 0.5, 1e-3 * mean)


# --- the CDF -------------------------------------------------------------------------------------
MODERATE = [  # (d1, d2, λ): both sides of the switch at max(1000, d2), p from 1 to 8192
    (1, 3, 0.0), (1, 3, 25.0), (1, 3, 2000.0), (1, 200, 150.0), (1, 200, 5000.0),
    (6, 50, 40.0), (6, 50, 1500.0), (64, 3, 900.0), (64, 3, 1100.0), (300, 20000, 18000.0),
    (300, 20000, 22000.0), (2048, 57951, 60000.0), (2048, 57951, 15000.0), (8192, 3, 5000.0),
]  # fmt: skip


@pytest.mark.parametrize("d1,d2,lam", MODERATE)
def test_ncf_cdf_against_the_poisson_mixture(d1, d2, lam):
    for z in (-2.0, 0.0, 2.0):
        x = _transition_x(d1, d2, lam, z)
        assert ncf_cdf(x, d1, d2, lam) == pytest.approx(_ncf_poisson(x, d1, d2, lam), abs=1e-10)


@pytest.mark.parametrize("d1,d2,lam", [(1, 200, 5000.0), (64, 3, 1100.0), (2048, 57951, 60000.0)])
def test_both_sides_of_the_switch_are_accurate(monkeypatch, d1, d2, lam):
    # force each method where the other would be used; both agree with the reference
    x = _transition_x(d1, d2, lam, 0.5)
    reference = _ncf_poisson(x, d1, d2, lam)
    quadrature = intervals._ncf_cdf_quadrature(x, d1, d2, lam)
    assert quadrature == pytest.approx(reference, abs=1e-10)
    monkeypatch.setattr(intervals, "NCF_SWITCH_LAMBDA", math.inf)
    assert ncf_cdf(x, d1, d2, lam) == pytest.approx(reference, abs=1e-10)  # the series


HUGE = [  # (d1, d2, λ, z): beyond the series (NaN across the transition from λ ≈ 1e10)
    (1, 3, 1e10, -1.5), (1, 57951, 1.2e10, 1.0), (3, 40, 1e14, -1.0), (2048, 57951, 1.2e10, 1.0),
    (8192, 991807, 2.5e13, -1.5),
]  # fmt: skip


@pytest.mark.parametrize("d1,d2,lam,z", HUGE)
def test_ncf_cdf_at_huge_noncentrality(d1, d2, lam, z):
    x = _transition_x(d1, d2, lam, z)
    value = ncf_cdf(x, d1, d2, lam)
    assert 1e-3 < value < 1 - 1e-3
    assert value == pytest.approx(_ncf_normal(x, d1, d2, lam), abs=1e-11)


def test_the_two_references_agree():
    # where both apply (λ ≫ 1 and the Poisson bulk small enough to sum) they agree
    for d1, d2, lam in ((1, 50, 3e5), (5, 30, 2e5)):
        x = _transition_x(d1, d2, lam, 0.7)
        assert _ncf_normal(x, d1, d2, lam) == pytest.approx(_ncf_poisson(x, d1, d2, lam), abs=1e-13)


# --- the interval --------------------------------------------------------------------------------
INTERVALS = [  # (m, n, r, SNR)
    (30000, 30000, 2048, 0.0), (30000, 30000, 2048, 1.0), (30000, 30000, 2048, 3.0),
    (30000, 30000, 2048, 900.0), (30000, 30000, 2048, 1e4), (500000, 500000, 8192, 1e4),
    (500000, 500000, 8192, 0.5), (10, 12, 1, 2.0), (3, 3, 1, 1e4), (40, 40, 76, 1.5),
    (2000, 100, 1, 50.0), (4096, 4096, 2048, 2.0), (3000, 100, 50, 4.0), (30, 30, 6, 1.0),
]  # fmt: skip


def _expected_t(m, n, r, snr):
    total = m + n
    return (total - 2) / (total - r - 3) * (snr**2 + r * total / (m * n))


def _reference(x, d1, d2, lam):
    return _ncf_poisson(x, d1, d2, lam) if lam < 1e6 else _ncf_normal(x, d1, d2, lam)


@pytest.mark.parametrize("m,n,r,snr", INTERVALS)
def test_interval_solves_the_defining_equations(m, n, r, snr):
    t = _expected_t(m, n, r, snr)
    low, high = ncf_interval(t, m, n, r)
    total, d2 = m + n, m + n - r - 1
    x = t * d2 * m * n / (r * (total - 2) * total)
    lam = lambda s: m * n / total * s * s  # noqa: E731
    assert high > 0 and low <= high and math.isfinite(high)
    for limit, target in ((low, 0.975), (high, 0.025)):
        if limit > 0:
            assert _reference(x, r, d2, lam(limit)) == pytest.approx(target, abs=2e-8)
        else:  # λ = 0 already leaves at most the target above x
            assert _reference(x, r, d2, 0.0) <= target + 1e-12
    if snr >= 30:  # far from zero the interval is a proper one around the SNR
        assert 0 < low < snr < high


def test_huge_snr_interval_has_the_width_of_the_sampling_spread():
    # at λ ≫ d2 the SNR estimate's relative SD is sqrt(1/λ + 1/(2·d2)) (numerator and
    # denominator of the F statistic); the interval is ±1.96 of it, to a few per cent
    m = n = 30000
    r, snr = 2048, 900.0
    total = m + n
    low, high = ncf_interval(_expected_t(m, n, r, snr), m, n, r)
    lam, d2 = m * n / total * snr**2, total - r - 1
    sd = snr * math.sqrt(1 / lam + 1 / (2 * d2))
    assert (high - low) == pytest.approx(2 * 1.96 * sd, rel=0.03)
    assert low == pytest.approx(snr - 1.96 * sd, abs=0.05 * sd + 1e-3)


@pytest.mark.parametrize("m,n,r", [(30000, 30000, 2048), (30, 30, 6), (3000, 100, 50), (3, 3, 1)])
def test_interval_is_monotone_and_never_degenerate(m, n, r):
    limits = [ncf_interval(_expected_t(m, n, r, s), m, n, r) for s in np.geomspace(1e-2, 1e4, 25)]
    lows, highs = zip(*limits, strict=True)
    assert all(h > 0 for h in highs) and all(lo < h for lo, h in limits)
    assert list(lows) == sorted(lows) and list(highs) == sorted(highs)
    assert lows[-1] > 1e3  # at SNR 1e4 the lower limit is far from 0


def test_interval_refuses_a_bad_t():
    for t in (math.nan, math.inf, -1.0):
        with pytest.raises(ValueError, match="finite T"):
            ncf_interval(t, 30, 30, 6)

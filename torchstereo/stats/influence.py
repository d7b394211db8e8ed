"""An SNR interval that holds when the images are not Gaussian (docs/design.md, Statistics 9).

The exact intervals (χ² for a known Δ, noncentral F for unknown means) assume Gaussian images
with one covariance. MIP of lumpy backgrounds, a non-linear S or T and given images break that:
the decision variable ``t = wᵀg`` (w = K⁺Δ, the Hotelling template) has heavy tails and the
classes' variances differ, so the exact interval is too narrow (it covers about 70% at a
nominal 95% for the paper's lumpy MIP views).

The statistic ``T = Δᵀ K⁻¹ Δ`` is a smooth function of the class means and the covariance. Its
influence function (the first-order change of T when one image is added) depends on that image
only through its centred decision variable ``u = wᵀ(g − μ_c)``, since
``dT = 2wᵀdΔ − wᵀ dK w``. Per image of the signal-absent (c = 1, m images) and signal-present
(c = 2, n images) class, with N = m + n and ``s_c² = wᵀ K_c w``:

- unknown means, pooled K:  ``ψ₁ = −2u/m − (u² − s₁²)/N``,  ``ψ₂ = +2u/n − (u² − s₂²)/N``;
- known Δ, K pooled about the adjusted means:  ``ψ_c = −(u² − s_c²)/N``;
- known Δ, K from the signal-absent images alone:  ``ψ₁ = −(u² − s₁²)/m``.

Summing ``E[ψ²]`` over the images gives the first-order variance of T̂; for unknown means

    Var T̂ ≈ 4s₁²/m + 4s₂²/n + (m·v₁ + n·v₂)/N² + 4(μ₃,₁ − μ₃,₂)/N,

with ``v_c = Var(u²) = s_c⁴(κ_c + 2)`` (κ the excess kurtosis) and ``μ₃`` the third central
moment. For Gaussian classes with one covariance (s₁² = s₂² = T, κ = μ₃ = 0) this is
``4T·N/(mn) + 2T²/N``, the first-order variance of the exact distribution.

The exact interval also carries what the first order misses, the inflation of the variance by
the p/N of a high-dimensional covariance estimate, and that part comes from averages over all p
directions, which are close to Gaussian whatever the image distribution. So the interval
reported here keeps the exact interval's shape and p/N correction and widens (or narrows) it
about the point estimate by the ratio ``q = sqrt(Var T̂ / Var_Gaussian T̂)`` of the two
first-order standard errors (the same ratio for SNR, SNR² and AUC, which are monotone maps of
T to first order):

    low = snr − q·(snr − low_exact),      high = snr + q·(high_exact − snr).

The moments s_c² come from the full class scatters; the standardised skewness and kurtosis
from the decision variables of a sample of each class's images (the run keeps the first
``interval_sample`` readout vectors of each class). A replicate study with a known truth
(docs/RESULTS.md) checks the coverage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "INTERVAL_METHODS",
    "DecisionMoments",
    "decision_moments",
    "influence_variance",
    "gaussian_influence_variance",
    "scaled_interval",
    "influence_values",
]

#: The interval methods a result can name: the exact (Gaussian) one, or the exact one rescaled
#: by the influence-function standard-error ratio.
INTERVAL_METHODS = ("exact", "influence")


@dataclass(frozen=True)
class DecisionMoments:
    """Moments of one class's centred decision variable ``u = wᵀ(g − μ)``.

    ``variance`` is s² (from the class's full scatter), ``skewness`` and ``excess_kurtosis``
    are standardised (from a sample of ``n_sample`` images)."""

    variance: float
    skewness: float
    excess_kurtosis: float
    n_sample: int

    @property
    def third(self) -> float:
        """The third central moment μ₃ = skewness·s³."""
        return self.skewness * self.variance**1.5

    @property
    def square_variance(self) -> float:
        """``Var(u²) = s⁴·(κ + 2)``."""
        return self.variance**2 * (self.excess_kurtosis + 2.0)


def decision_moments(decision: Tensor, variance: float) -> DecisionMoments:
    """Standardised skewness and excess kurtosis of a sample of decision variables ``(k,)``
    (k ≥ 4; moments about the sample mean, in float64), with the class variance ``variance``
    given from the full scatter. A sample without spread has no shape to measure: it gives
    the Gaussian values (skewness 0, excess kurtosis 0), so that nothing is rescaled."""
    u = torch.as_tensor(decision, dtype=torch.float64).reshape(-1)
    if u.numel() < 4:
        raise ValueError(f"decision moments need at least 4 values; got {u.numel()}")
    if not bool(torch.isfinite(u).all()):
        raise ValueError("decision variables contain NaN or infinite values")
    u = u - u.mean()
    m2 = float((u * u).mean())
    if not m2 > 0.0:
        return DecisionMoments(float(variance), 0.0, 0.0, int(u.numel()))
    skewness = float((u**3).mean()) / m2**1.5
    kurtosis = float((u**4).mean()) / m2**2 - 3.0
    return DecisionMoments(float(variance), skewness, kurtosis, int(u.numel()))


def influence_variance(
    absent: DecisionMoments,
    present: DecisionMoments | None,
    m: int,
    n: int,
    *,
    estimator: str,
) -> float:
    """First-order variance of T̂ from the influence function (module docstring).

    ``estimator``: ``"unknown_means"``, ``"known_difference"`` with ``present`` (pooled about
    the adjusted means) or without it (covariance from the signal-absent images alone)."""
    if estimator == "unknown_means":
        total = m + n
        return (
            4.0 * absent.variance / m
            + 4.0 * present.variance / n
            + (m * absent.square_variance + n * present.square_variance) / total**2
            + 4.0 * (absent.third - present.third) / total
        )
    if estimator != "known_difference":
        raise ValueError(f"no influence variance for the {estimator!r} estimator")
    if present is None:
        return absent.square_variance / m
    total = m + n
    return (m * absent.square_variance + n * present.square_variance) / total**2


def influence_values(
    u: Tensor, variance: float, m: int, n: int, *, cls: str, estimator: str, pooled: bool
) -> Tensor:
    """The per-image influence ψ of images whose centred decision variables are ``u`` (about
    their class mean), of class ``cls`` (``"absent"`` or ``"present"``; variance s_c²): the
    terms whose sum over the images is the first-order change of T̂ (module docstring).
    ``Var T̂ ≈ Σ_c n_c·E[ψ_c²]``, and two estimates from the same images covary by
    ``Σ_c n_c·E[ψ_c ψ′_c]`` (the paired gain intervals of the report)."""
    u = torch.as_tensor(u, dtype=torch.float64)
    total = m + n
    count = total if pooled else m
    psi = -(u * u - variance) / count
    if estimator == "unknown_means":
        psi = psi + (-2.0 * u / m if cls == "absent" else 2.0 * u / n)
    return psi


def gaussian_influence_variance(t: float, m: int, n: int, *, estimator: str, pooled: bool) -> float:
    """:func:`influence_variance` for Gaussian classes with one covariance: s² = T, κ = μ₃ = 0
    (``4T·N/(mn) + 2T²/N`` for unknown means, ``2T²/N`` pooled, ``2T²/m`` from the
    signal-absent images alone)."""
    total = m + n
    if estimator == "unknown_means":
        return 4.0 * t * total / (m * n) + 2.0 * t * t / total
    return 2.0 * t * t / (total if pooled else m)


def scaled_interval(snr: float, low: float, high: float, ratio: float) -> tuple[float, float]:
    """The exact interval ``[low, high]`` widened about ``snr`` by the SE ``ratio`` (≥ 0),
    kept at SNR ≥ 0: ``[max(snr − q(snr − low), 0), snr + q(high − snr)]``."""
    if not math.isfinite(snr):
        return low, high
    return max(snr - ratio * (snr - low), 0.0), snr + ratio * (high - snr)

"""Hotelling observer: ``SNR² = Δᵀ K⁺ Δ`` (paper Eq. 4) with a Moore–Penrose pseudo-inverse.

The pseudo-inverse goes through a symmetric eigendecomposition ``K = U diag(λ) Uᵀ`` in float64
(``torch.linalg.eigh``); eigenvalues ``λᵢ > rtol·λmax`` are kept, their count is the effective
rank r, and

    T = Δᵀ K⁺ Δ = Σ_{kept} (uᵢᵀΔ)² / λᵢ,   w = K⁺Δ = Σ_{kept} uᵢ (uᵢᵀΔ)/λᵢ  (Hotelling template).

When the eigenvalues alone (``eigvalsh``) show that all p are kept, K⁺ = K⁻¹ and T, w come
from a Cholesky solve instead (same result to round-off, the condition number being below
1/rtol; about half the time of ``eigh`` at p = 2048).

``rtol = 1e-4`` is the tolerance the paper passed to Matlab's ``pinv`` (Section 2.5). Matlab's
second argument is an *absolute* threshold on singular values; a relative one is used here so
that the result does not depend on the units of the data (the two agree when λmax ≈ 1, as for
unit-variance white noise). Stereo pairs at β = 0 are exactly rank deficient
(left = right): only the r = p/2 directions ``[u; u]/√2`` carry variance and Δ = [d; d] lies in
their span, so T equals the single-view value. A component of Δ in the discarded subspace is
ignored (it would make the ideal linear observer's SNR infinite).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "HotellingForm",
    "hotelling_form",
    "as_vector",
    "as_covariance",
]


@dataclass(frozen=True)
class HotellingForm:
    """``t = Δᵀ K⁺ Δ`` (float), ``template = K⁺Δ`` (float64 ``(p,)``), effective ``rank``."""

    t: float
    template: Tensor
    rank: int


def as_vector(delta, name: str = "delta") -> Tensor:
    """``delta`` as a finite float64 ``(p,)`` tensor (``ValueError`` otherwise)."""
    delta = torch.as_tensor(delta)
    if delta.is_complex() or delta.dim() != 1 or delta.numel() == 0:
        raise ValueError(
            f"{name} must be a real vector of shape (p,); got shape {tuple(delta.shape)}"
        )
    delta = delta.to(torch.float64)
    if not bool(torch.isfinite(delta).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    return delta


def as_covariance(covariance, p: int, name: str = "covariance") -> Tensor:
    """``covariance`` as a finite symmetric float64 ``(p, p)`` tensor (else ``ValueError``)."""
    covariance = torch.as_tensor(covariance)
    if covariance.is_complex() or covariance.shape != (p, p):
        raise ValueError(
            f"{name} must be a real ({p}, {p}) matrix; got shape {tuple(covariance.shape)}"
        )
    covariance = covariance.to(torch.float64)
    if not bool(torch.isfinite(covariance).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    scale = float(covariance.abs().max())
    asymmetry = float((covariance - covariance.T).abs().max())
    if asymmetry > 1e-8 * scale:
        raise ValueError(
            f"{name} must be symmetric; max |K - Kᵀ| = {asymmetry:.3g} (max |K| = {scale:.3g})"
        )
    return covariance


def _check_rtol(rtol: float) -> float:
    rtol = float(rtol)
    if not 0.0 < rtol < 1.0:
        raise ValueError(f"rtol must be in (0, 1); got {rtol}")
    return rtol


def hotelling_form(delta, covariance, *, rtol: float = 1e-4) -> HotellingForm:
    """``Δᵀ K⁺ Δ``, ``K⁺Δ`` and the effective rank of ``covariance`` (Eq. 4), by ``eigh``.

    Shapes: ``delta (p,)``, ``covariance (p, p)``, any real dtype (computed in float64).
    Raises ``ValueError`` for mismatched shapes, non-finite values, an asymmetric matrix, no
    positive eigenvalue, or an eigenvalue below ``−max(rtol, 1e-8)·λmax`` (not positive
    semi-definite).

    Example:
        >>> form = hotelling_form(torch.tensor([1.0, 2.0]), torch.diag(torch.tensor([1.0, 4.0])))
        >>> form.t, form.rank, form.template.tolist()
        (2.0, 2, [1.0, 0.5])
    """
    rtol = _check_rtol(rtol)
    delta = as_vector(delta)
    covariance = as_covariance(covariance, delta.numel())
    eigenvalues = torch.linalg.eigvalsh(covariance)
    top, bottom = float(eigenvalues[-1]), float(eigenvalues[0])
    if top <= 0.0:
        raise ValueError(f"covariance has no positive eigenvalue (largest {top:.3g})")
    if bottom < -max(rtol, 1e-8) * top:
        raise ValueError(
            f"covariance is not positive semi-definite: eigenvalue {bottom:.3g} "
            f"against largest {top:.3g}"
        )
    if bottom > rtol * top:
        # every eigenvalue kept: K⁺ = K⁻¹, and with condition number below 1/rtol a Cholesky
        # solve gives it to round-off at a fraction of the cost of the eigenvectors
        factor, info = torch.linalg.cholesky_ex(covariance)
        if int(info) == 0:
            template = torch.cholesky_solve(delta[:, None], factor)[:, 0]
            return HotellingForm(t=float(delta @ template), template=template, rank=delta.numel())
    eigenvalues, vectors = torch.linalg.eigh(covariance)
    keep = eigenvalues > rtol * top
    u = vectors[:, keep]
    coefficients = (u.T @ delta) / eigenvalues[keep]
    t = float(torch.dot(u.T @ delta, coefficients))
    return HotellingForm(t=t, template=u @ coefficients, rank=int(keep.sum()))

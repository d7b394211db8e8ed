"""Hotelling observer: ``SNR² = Δᵀ K⁺ Δ`` (paper Eq. 4) with a Moore–Penrose pseudo-inverse.

The pseudo-inverse goes through a symmetric eigendecomposition ``K = U diag(λ) Uᵀ`` in float64
(``torch.linalg.eigh``). Two ranks are told apart (docs/design.md, Statistics):

- the **structural rank** r_s, the number of eigenvalues ``λᵢ > λmax·p·eps`` (eps = 2.2e-16, the
  rule of ``numpy.linalg.matrix_rank`` and ``torch.linalg.matrix_rank``). It separates exact
  deficiencies (the identical views of a β = 0 stereo pair, pixels that never vary, pixels that
  are linear combinations of others) from real variance, however small;
- the **rank used** r, the number of eigenvalues kept by the :class:`PinvRule`: by default the
  same cut (r = r_s); with ``atol`` (Matlab's ``pinv(K, atol)``, an absolute threshold in data
  units², the paper's 1e-4) or ``rtol`` (relative to λmax) the cut is
  ``max(atol, rtol·λmax, λmax·p·eps)``, so r ≤ r_s.

Then, over the kept eigenvalues,

    T = Δᵀ K⁺ Δ = Σ_{kept} (uᵢᵀΔ)² / λᵢ,   w = K⁺Δ = Σ_{kept} uᵢ (uᵢᵀΔ)/λᵢ  (Hotelling template).

When every eigenvalue is kept, K⁺ = K⁻¹ and T, w come from a Cholesky solve instead (same
result to round-off; about half the time of ``eigh`` at p = 2048). From p = 512 on, that every
eigenvalue is kept is shown by a Cholesky factorisation of K shifted down by a little more than
the cut, with λmax for the cut from a Lanczos iteration (:func:`_cut_if_all_kept`); where it
cannot be shown (a rank deficiency, a smallest eigenvalue near the cut), and for smaller
matrices, the eigenvalues (``eigvalsh``) decide.

Stereo pairs at β = 0 are exactly rank deficient (left = right): only the r = p/2 directions
``[u; u]/√2`` carry variance and Δ = [d; d] lies in their span, so T equals the single-view value.
A component of Δ outside the structural range (Δ ≠ 0 on pixels that never vary) makes the ideal
linear observer's SNR infinite: :attr:`HotellingForm.infinite` says so, and the estimators report
``snr = inf``. A component in directions cut by a truncating rule is ignored.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from torchstereo.stats.threads import Beside, one_thread

__all__ = [
    "EPS",
    "OUTSIDE_RTOL",
    "ZERO_VARIANCE_RTOL",
    "HotellingForm",
    "PinvRule",
    "hotelling_form",
    "as_pinv_rule",
    "as_vector",
    "as_covariance",
]

EPS = float(torch.finfo(torch.float64).eps)
"""Machine epsilon of float64 (2.2e-16): the structural cut is ``λmax·p·EPS``."""

ZERO_VARIANCE_RTOL = 64 * float(torch.finfo(torch.float64).eps)
"""A pixel whose standard deviation is below ``ZERO_VARIANCE_RTOL`` times its RMS value varies
by round-off of its own values only: a zero-variance pixel (:func:`hotelling_form`)."""

OUTSIDE_RTOL = 1e-5
"""A component of Δ outside the structural range below ``OUTSIDE_RTOL·|Δ|`` (plus the
eigenvector round-off) is taken for round-off of Δ, not for signal on zero-variance directions."""


@dataclass(frozen=True)
class PinvRule:
    """Which eigenvalues of a covariance the pseudo-inverse keeps (docs/design.md, Statistics).

    ``atol``: keep ``λ > atol`` (Matlab's ``pinv(K, atol)``: absolute, in data units²; the paper
    used 1e-4). ``rtol``: keep ``λ > rtol·λmax``. Neither (the default): the structural rule
    ``λ > λmax·p·eps``. The cut applied is ``max(atol, rtol·λmax, λmax·p·eps)``: a rule can
    only remove directions that carry variance, never keep round-off.

    Example:
        >>> PinvRule().threshold(2.0, 10) == 2.0 * 10 * EPS, str(PinvRule(atol=1e-4))
        (True, 'atol=0.0001')
    """

    atol: float | None = None
    rtol: float | None = None

    def __post_init__(self) -> None:
        if self.atol is not None:
            atol = float(self.atol)
            if not (math.isfinite(atol) and atol > 0.0):
                raise ValueError(f"atol must be a finite number > 0 (or None); got {self.atol!r}")
            object.__setattr__(self, "atol", atol)
        if self.rtol is not None:
            rtol = float(self.rtol)
            if not 0.0 < rtol < 1.0:
                raise ValueError(f"rtol must be in (0, 1) (or None); got {self.rtol!r}")
            object.__setattr__(self, "rtol", rtol)

    @property
    def truncates(self) -> bool:
        """Whether the rule may cut below the structural rank (``atol`` or ``rtol`` given)."""
        return self.atol is not None or self.rtol is not None

    @staticmethod
    def structural_threshold(top: float, p: int) -> float:
        """``λmax·p·eps``: eigenvalues at or below it are round-off of exact zeros."""
        return top * p * EPS

    def threshold(self, top: float, p: int) -> float:
        """The eigenvalue cut for largest eigenvalue ``top`` of a ``p × p`` matrix."""
        cut = max(self.atol or 0.0, (self.rtol or 0.0) * top)
        return max(cut, self.structural_threshold(top, p))

    def __str__(self) -> str:
        values = (("atol", self.atol), ("rtol", self.rtol))
        parts = [f"{name}={value:g}" for name, value in values if value is not None]
        return ",".join(parts) if parts else "structural"


def as_pinv_rule(pinv=None, *, rtol: float | None = None, atol: float | None = None) -> PinvRule:
    """A :class:`PinvRule` from a rule, a mapping ``{atol, rtol}`` or the keywords.

    The keywords fill what ``pinv`` leaves unset; a keyword that contradicts ``pinv`` raises.
    """
    if pinv is None:
        base = PinvRule()
    elif isinstance(pinv, PinvRule):
        base = pinv
    elif isinstance(pinv, Mapping):
        unknown = set(pinv) - {"atol", "rtol"}
        if unknown:
            raise ValueError(f"pinv takes the keys atol and rtol; got {sorted(unknown)}")
        base = PinvRule(atol=pinv.get("atol"), rtol=pinv.get("rtol"))
    else:
        raise ValueError(f"pinv must be a PinvRule, a mapping or None; got {type(pinv).__name__}")
    values = {"atol": base.atol, "rtol": base.rtol}
    for name, value in (("atol", atol), ("rtol", rtol)):
        if value is None:
            continue
        if values[name] is not None and float(values[name]) != float(value):
            raise ValueError(f"{name} given twice: {values[name]!r} (pinv) and {value!r}")
        values[name] = value
    return PinvRule(**values)


@dataclass(frozen=True)
class HotellingForm:
    """The pseudo-inverse quadratic form and what the rank rule did.

    ``t = Δᵀ K⁺ Δ`` over the kept eigenvalues (float), ``template = K⁺Δ`` (float64 ``(p,)``),
    ``rank`` the rank used (eigenvalues kept), ``rank_structural`` the structural rank,
    ``threshold`` the eigenvalue cut applied, ``outside`` the norm of the component of Δ outside
    the structural range relative to |Δ|, and ``infinite`` whether that component is more than
    round-off, ``outside > OUTSIDE_RTOL + p·eps·λmax/λmin`` with λmin the smallest structural
    eigenvalue (then Δᵀ K⁺ Δ is finite but the ideal linear observer's SNR is infinite).
    """

    t: float
    template: Tensor
    rank: int
    rank_structural: int = -1
    threshold: float = 0.0
    outside: float = 0.0
    infinite: bool = False

    def __post_init__(self) -> None:
        if self.rank_structural < 0:
            object.__setattr__(self, "rank_structural", self.rank)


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


def as_covariance(
    covariance, p: int, name: str = "covariance", *, check_symmetry: bool = True
) -> Tensor:
    """``covariance`` as a finite symmetric float64 ``(p, p)`` tensor (else ``ValueError``;
    without ``check_symmetry`` the caller vouches for the symmetry)."""
    covariance = torch.as_tensor(covariance)
    if covariance.is_complex() or covariance.shape != (p, p):
        raise ValueError(
            f"{name} must be a real ({p}, {p}) matrix; got shape {tuple(covariance.shape)}"
        )
    covariance = covariance.to(torch.float64)
    scale = 0.0
    if p:
        low, high = torch.aminmax(covariance)  # (a NaN propagates into both)
        scale = max(float(high), -float(low))
    if not math.isfinite(scale):
        raise ValueError(f"{name} contains NaN or infinite values")
    asymmetry = _asymmetry(covariance) if check_symmetry else 0.0
    if asymmetry > 1e-8 * scale:
        raise ValueError(
            f"{name} must be symmetric; max |K - Kᵀ| = {asymmetry:.3g} (max |K| = {scale:.3g})"
        )
    return covariance


def _asymmetry(covariance: Tensor, block: int = 128) -> float:
    """``max |K − Kᵀ|``: |K − Kᵀ| is symmetric, so its upper part is compared, a block row at
    a time against the block column below it, so that the transposed reads stay in the cache
    (docs/RESULTS.md, "Measurements behind the code's choices")."""
    p = covariance.shape[0]
    largest = 0.0
    for start in range(0, p, block):
        stop = min(start + block, p)
        rows, columns = covariance[start:stop, start:], covariance[start:, start:stop].T
        largest = max(largest, float((rows - columns).abs().amax()))
    return largest


def hotelling_form(
    delta,
    covariance,
    *,
    rtol: float | None = None,
    atol: float | None = None,
    pinv=None,
    second_moment=None,
    assume_symmetric: bool = False,
) -> HotellingForm:
    """``Δᵀ K⁺ Δ``, ``K⁺Δ`` and the ranks of ``covariance`` (Eq. 4), by ``eigh``.

    Shapes: ``delta (p,)``, ``covariance (p, p)``, any real dtype (computed in float64). The
    pseudo-inverse keeps the eigenvalues above the cut of ``pinv`` (a :class:`PinvRule` or a
    mapping; ``rtol``/``atol`` as keywords): by default the structural rule ``λ > λmax·p·eps``.
    Raises ``ValueError`` for mismatched shapes, non-finite values, an asymmetric matrix, no
    positive eigenvalue, or an eigenvalue below ``−max(1e-8·λmax, cut)`` (not positive
    semi-definite).

    Under the structural rule the rank decision and the solve are made on the
    correlation-scaled matrix ``D^-1/2 K D^-1/2`` (D = diag K) with ``D^-1/2 Δ``, so that they
    do not depend on the pixels' units: pixels scaled by 1e-8 keep their directions, where
    the unscaled cut λmax·p·eps would drop them. T is invariant under the scaling, and the
    template is mapped back (``K⁺Δ`` up to directions of zero variance). A pixel whose variance
    is round-off of its own values, ``D_i ≤ (ZERO_VARIANCE_RTOL)²·second_moment_i``
    (``second_moment``: the pixels' mean squares E[x²], ``(p,)``; without it only D_i = 0),
    is a zero-variance pixel: it is left out of the scaled matrix, and Δ on it makes the SNR
    infinite. The truncating rules (``atol``, ``rtol``) cut the eigenvalues of K itself, in
    data units², as Matlab's ``pinv`` does. ``threshold`` is the cut in the matrix decided on.
    ``assume_symmetric`` skips the symmetry check for a matrix symmetric by construction (the
    estimators' mirrored scatters); the other checks stay.

    Example:
        >>> form = hotelling_form(torch.tensor([1.0, 2.0]), torch.diag(torch.tensor([1.0, 4.0])))
        >>> form.t, form.rank, form.template.tolist()
        (2.0, 2, [1.0, 0.5])
        >>> hotelling_form(torch.tensor([1.0, 2.0]), torch.diag(torch.tensor([1.0, 0.0]))).infinite
        True
    """
    rule = as_pinv_rule(pinv, rtol=rtol, atol=atol)
    delta = as_vector(delta)
    p = delta.numel()
    with one_thread(delta.device.type == "cpu" and p <= SMALL_FACTOR_P):
        covariance = as_covariance(covariance, p, check_symmetry=not assume_symmetric)
        return _scaled_form(delta, covariance, rule, second_moment)


#: Covariances up to this side are checked and factorised on one CPU thread
#: (:func:`torchstereo.stats.threads.one_thread`): on two threads the eigenvalues took several
#: times longer while other processes kept the cores busy, and a fixed count keeps the numbers
#: independent of the load (docs/RESULTS.md, "Measurements behind the code's choices").
SMALL_FACTOR_P = 4096


def _scaled_form(delta: Tensor, covariance: Tensor, rule: PinvRule, second_moment) -> HotellingForm:
    """:func:`hotelling_form` after its checks: the structural rule on the correlation-scaled
    matrix, a truncating rule on ``covariance`` itself."""
    if rule.truncates:
        return _eigen_form(delta, covariance, rule)
    variance = covariance.diagonal()
    if bool((variance < -1e-8 * float(variance.abs().max())).any()):
        raise ValueError(
            "covariance is not positive semi-definite: a diagonal entry is "
            f"{float(variance.min()):.3g} against largest {float(variance.max()):.3g}"
        )
    variance = variance.clamp_min(0.0)
    zero = variance <= 0.0
    if second_moment is not None:
        reference = torch.as_tensor(second_moment, dtype=torch.float64).to(variance.device)
        zero |= variance <= ZERO_VARIANCE_RTOL**2 * reference
    scale = torch.where(zero, torch.ones_like(variance), variance.sqrt())
    scaled = torch.div(covariance, scale[:, None]).div_(scale[None, :])
    scaled[zero, :] = 0.0
    scaled[:, zero] = 0.0
    if bool(zero.all()):
        raise ValueError("covariance has no positive eigenvalue (every variance is zero)")
    form = _eigen_form(delta / scale, scaled, rule)
    return dataclasses.replace(form, template=form.template / scale)


#: From this side on, a CPU covariance that is factorised on one thread has its Cholesky factor
#: computed on a second thread while the eigenvalues are computed on the first, or its λmax
#: while the first shows that every eigenvalue is kept (:func:`_cut_if_all_kept`).
BESIDE_P = 512

#: From this side on, a CPU covariance whose eigenvalues are all kept is shown to be so without
#: its eigenvalues (:func:`_cut_if_all_kept`): from p = 512 to 4096 two factorisations with
#: λmax by Lanczos iteration beside them take 0.54–0.71 of the time of ``eigvalsh`` with its
#: factor beside it (docs/RESULTS.md, "Measurements behind the code's choices").
ALL_KEPT_PROOF_P = 512

#: The shifted factorisation of :func:`_cut_if_all_kept` moves the spectrum down by the cut plus
#: this many times λ̄·p·eps (λ̄ ≥ λmax), the order of a Cholesky factorisation's backward error.
ALL_KEPT_ROOM = 4.0


#: ARPACK restarts (about ten matrix-vector products each) before :func:`_largest_eigenvalue`
#: gives up: the sample covariance of white-noise stereo views at p = 2048 needs 81 products.
LANCZOS_RESTARTS = 30

#: The relative residual at which :func:`_largest_eigenvalue` stops.
LANCZOS_TOL = 1e-10


class _Cancelled(Exception):
    """Raised inside a Lanczos iteration that nobody waits for any more."""


def _largest_eigenvalue(covariance: Tensor, stop: threading.Event | None = None) -> float | None:
    """λmax of a symmetric CPU matrix by Lanczos iteration (ARPACK through
    ``scipy.sparse.linalg.eigsh``), from a fixed pseudo-random start so that the value does
    not change between runs; ``None`` if ARPACK does not converge within
    :data:`LANCZOS_RESTARTS` restarts (a top of eigenvalues clustered closer than its
    residual can resolve) or ``stop`` is set.

    ARPACK stops at a residual ``|Kx − θx| ≤ 1e-10·θ``. The Ritz value θ is then within that
    of an eigenvalue, and within about residual²/gap of it (Kato–Temple), round-off wherever the
    top is apart from the next eigenvalue by more than 1e-4·θ; ``tol=0`` (a residual of eps)
    needs twice the products for the same value."""
    import numpy as np
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

    p = covariance.shape[0]

    def product(vector):
        if stop is not None and stop.is_set():
            raise _Cancelled
        return (covariance @ torch.from_numpy(np.ascontiguousarray(vector).reshape(p))).numpy()

    operator = LinearOperator((p, p), matvec=product, dtype=np.float64)
    start = np.random.default_rng(0).standard_normal(p)
    try:
        (top,) = eigsh(
            operator, k=1, which="LA", tol=LANCZOS_TOL, maxiter=LANCZOS_RESTARTS, v0=start,
            return_eigenvectors=False,
        )  # fmt: skip
    except (ArpackNoConvergence, _Cancelled):
        return None
    return float(top)


def _beside(covariance: Tensor, function) -> Beside:
    """``function()`` on a second core (:class:`~torchstereo.stats.threads.Beside`) for a CPU
    matrix of side :data:`BESIDE_P` or more."""
    start = covariance.device.type == "cpu" and covariance.shape[-1] >= BESIDE_P
    return Beside(function, start=start)


def _cut_if_all_kept(covariance: Tensor, rule: PinvRule) -> tuple[float, Tensor] | None:
    """The cut of ``rule`` and the Cholesky factor of ``covariance`` when every eigenvalue is
    shown to lie above the cut without computing the eigenvalues; ``None`` when not shown
    (the eigenvalues then decide).

    With λ̄ = max row sum of |K| ≥ λmax (Gershgorin), every eigenvalue is above the cut when
    ``K − (cut(λ̄) + ALL_KEPT_ROOM·λ̄·p·eps)·I`` has a Cholesky factor: the cut grows with
    λmax, and the factorisation's backward error is of order λmax·p·eps (Higham, Accuracy and
    Stability of Numerical Algorithms, Thm. 10.3), the size of the structural cut itself, which
    the room leaves for. A smallest eigenvalue near the cut, a zero-variance pixel or any exact
    deficiency makes the factorisation fail, and ``eigvalsh`` decides as it always did. The cut
    returned is that of λmax (:func:`_largest_eigenvalue`, computed beside the two
    factorisations), the eigenvalues' own to round-off.
    """
    p = covariance.shape[0]
    bound = float(torch.linalg.matrix_norm(covariance, ord=math.inf))
    shift = rule.threshold(bound, p) + ALL_KEPT_ROOM * EPS * p * bound
    if not (bound > 0.0 and float(covariance.diagonal().min()) > shift):
        return None  # (a diagonal entry at or below the shift: no factor, known at once)
    stop = threading.Event()
    largest = _beside(covariance, lambda: _largest_eigenvalue(covariance, stop))
    shifted = covariance.clone()
    shifted.diagonal().sub_(shift)
    shown = int(torch.linalg.cholesky_ex(shifted).info) == 0
    del shifted
    factor, info = torch.linalg.cholesky_ex(covariance) if shown else (None, 1)
    if not shown or int(info) != 0:
        stop.set()
        largest.wait()
        return None
    top = largest.result()
    if top is None or not 0.0 < top <= bound * (1.0 + 1e-8):
        return None
    return rule.threshold(top, p), factor


def _cut_from_eigenvalues(covariance: Tensor, rule: PinvRule) -> tuple[float, bool]:
    """The cut of ``rule`` and whether every eigenvalue lies above it, from ``eigvalsh``
    (``ValueError`` for no positive eigenvalue or a matrix that is not positive
    semi-definite)."""
    p = covariance.shape[0]
    eigenvalues = torch.linalg.eigvalsh(covariance)
    top, bottom = float(eigenvalues[-1]), float(eigenvalues[0])
    if top <= 0.0:
        raise ValueError(f"covariance has no positive eigenvalue (largest {top:.3g})")
    cut = rule.threshold(top, p)
    if bottom < -max(1e-8 * top, cut):
        raise ValueError(
            f"covariance is not positive semi-definite: eigenvalue {bottom:.3g} "
            f"against largest {top:.3g}"
        )
    return cut, bottom > cut


def _solved(delta: Tensor, cut: float, factor: Tensor) -> HotellingForm:
    """T and w of a matrix that keeps every eigenvalue, from its Cholesky factor."""
    template = torch.cholesky_solve(delta[:, None], factor)[:, 0]
    return HotellingForm(
        t=float(delta @ template), template=template, rank=delta.numel(),
        rank_structural=delta.numel(), threshold=cut,
    )  # fmt: skip


def _eigen_form(delta: Tensor, covariance: Tensor, rule: PinvRule) -> HotellingForm:
    """:func:`hotelling_form` on one matrix: Cholesky when every eigenvalue is kept, else the
    eigendecomposition."""
    p = delta.numel()
    proof = covariance.device.type == "cpu" and p >= ALL_KEPT_PROOF_P
    shown = _cut_if_all_kept(covariance, rule) if proof else None
    if shown is not None:
        return _solved(delta, *shown)
    cholesky = _beside(covariance, lambda: tuple(torch.linalg.cholesky_ex(covariance)))
    cut, all_kept = _cut_from_eigenvalues(covariance, rule)
    if all_kept:
        # K⁺ = K⁻¹, and a Cholesky solve gives it to round-off (relative error about κ·eps, as
        # by eigh) at a fraction of the cost of the eigenvectors
        factor, info = cholesky.result()
        if int(info) == 0:
            return _solved(delta, cut, factor)
    cholesky.wait()  # (its thread done before eigh takes the cores)
    eigenvalues, vectors = torch.linalg.eigh(covariance)
    top = float(eigenvalues[-1])
    structural = eigenvalues > PinvRule.structural_threshold(top, p)
    keep = eigenvalues > cut
    projections = vectors.T @ delta
    coefficients = projections[keep] / eigenvalues[keep]
    t = float(torch.dot(projections[keep], coefficients))
    outside, infinite = 0.0, False
    norm = float(delta.norm())
    if norm > 0.0 and not bool(structural.all()):
        outside = float(projections[~structural].norm()) / norm
        # round-off of Δ itself (often rendered in float32: ~1e-7 per operation, OUTSIDE_RTOL
        # leaves room for a hundred) plus the mixing of the eigenvectors of the kept and the
        # null clusters, about eps·λmax/gap (Davis–Kahan; the gap is the smallest structural
        # eigenvalue)
        smallest = float(eigenvalues[structural].min()) if bool(structural.any()) else top
        allowance = OUTSIDE_RTOL + p * EPS * top / smallest
        infinite = outside > allowance
    return HotellingForm(
        t=t, template=vectors[:, keep] @ coefficients, rank=int(keep.sum()),
        rank_structural=int(structural.sum()), threshold=cut, outside=outside, infinite=infinite,
    )  # fmt: skip

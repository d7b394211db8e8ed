"""Paired intervals for the gain between observers that see the same images: the jackknife.

Two observers of one run (stereo angles β₀ and β₁ of a β × a′ grid) see the same background
realisations, so their SNRs are positively correlated and the gain SNR(β₁)/SNR(β₀) is known
far better than two independent intervals suggest. The delete-one-block jackknife (Efron &
Stein 1981; Quenouille 1956) estimates that: the images are cut into G consecutive blocks;
leaving block g out gives moments of (G − 1)/G of the images, exactly, by un-merging the block's
moments from the totals (:func:`unmerge_moments`, Chan's merge solved for one side); the gain
θ_(g) of every leave-out sample then gives

    se_J = sqrt((G − 1)/G · Σ_g (θ_(g) − θ̄)²),     θ̄ = mean of the θ_(g),

and the interval θ̂ ± t_{G−1, (1+level)/2} · se_J around the gain θ̂ of all the images.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from torchstereo.stats.moments import CovarianceAccumulator


def unmerge_moments(
    total: CovarianceAccumulator, part: CovarianceAccumulator
) -> CovarianceAccumulator:
    """The moments of the images of ``total`` that are not in ``part``: the merge of
    docs/design.md, Statistics 5, solved for one side.

    With ``n = n_a + n_b``: ``μ_a = (n μ − n_b μ_b)/n_a``, ``δ = μ_b − μ_a`` and
    ``M_a = M − M_b − δδᵀ·n_a n_b / n``. ``part`` must hold a subset of ``total``'s images;
    at least two images must remain.
    """
    if part.p != total.p:
        raise ValueError(f"cannot unmerge moments of p = {part.p} from p = {total.p}")
    remaining = total.n - part.n
    if remaining < 2:
        raise ValueError(
            f"leaving {part.n} of {total.n} images out leaves {remaining}; need at least 2"
        )
    device = total.device
    origin = total._shift  # both sides' means about the total's shift (moments, Offsets)
    part_mean = part.mean_about(origin).to(device)
    mean = (total.n * total.mean_about(origin) - part.n * part_mean) / remaining
    delta = part_mean - mean
    scatter = total.scatter - part.scatter.to(device)
    scatter -= torch.outer(delta, delta) * (remaining * part.n / total.n)
    out = CovarianceAccumulator(total.p, max_bytes=total.max_bytes, device=device)
    state = {
        "p": total.p,
        "n": remaining,
        "mean": mean,
        "scatter": 0.5 * (scatter + scatter.T),
        "shift": origin.clone(),
    }
    return out.load_state_dict(state)


@dataclass(frozen=True)
class JackknifeInterval:
    """A jackknife interval: the full-sample estimate, its standard error and the limits."""

    estimate: float
    se: float
    low: float
    high: float
    level: float
    n_blocks: int


def jackknife_interval(
    estimate: float, leave_outs: Sequence[float], *, level: float = 0.95
) -> JackknifeInterval:
    """The delete-one-block jackknife interval of ``estimate`` from its G leave-out values.

    Student's t with G − 1 degrees of freedom; G ≥ 2 (20 or more for a useful interval).
    """
    values = [float(v) for v in leave_outs]
    g = len(values)
    if g < 2:
        raise ValueError(f"the jackknife needs at least 2 leave-out values, got {g}")
    if not all(math.isfinite(v) for v in values) or not math.isfinite(float(estimate)):
        raise ValueError("the jackknife needs finite estimates; a leave-out value is not")
    if not 0.0 < float(level) < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    from scipy.stats import t

    mean = sum(values) / g
    se = math.sqrt((g - 1) / g * sum((v - mean) ** 2 for v in values))
    half = float(t.ppf((1 + float(level)) / 2, g - 1)) * se
    return JackknifeInterval(
        estimate=float(estimate),
        se=se,
        low=float(estimate) - half,
        high=float(estimate) + half,
        level=float(level),
        n_blocks=g,
    )

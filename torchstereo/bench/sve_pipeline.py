"""Where ``speed-vs-error`` meets the Observer: the analytic SNR of a linear S (the ``snr``
part) and an experiment's grid point (the ``convergence`` part)."""

from __future__ import annotations

from torch import Tensor

from torchstereo.render import Renderer
from torchstereo.stats import snr_theoretical


def analytic_snr(renderer: Renderer, background, signal, voxel_covariance: Tensor):
    """SNR of a linear S from Δ = A s and K_L = A K Aᵀ (:meth:`Observer.covariance`).

    ``voxel_covariance`` is the background's full ``(D·H·W, D·H·W)`` covariance, computed once
    for all the renderers compared (recomputing it per renderer would dominate).
    """
    from torchstereo.display import Identity
    from torchstereo.observer import Observer

    observer = Observer(
        name="speed-vs-error", background=background, signal=signal, renderer=renderer,
        display=Identity(),
    )  # fmt: skip
    return snr_theoretical(observer.delta(), observer.covariance(voxel_covariance))


def experiment_point(name: str, experiment: str, *, size: int, n_images: int, seed: int):
    """The composed config and the grid point (Observer and estimator) of ``experiment`` (a
    Hydra override such as ``experiment=stereo_v_white``) at ``size``³ with ``n_images`` per
    class and no report points; ``name`` labels the error raised unless its display is the
    identity."""
    from torchstereo.config import compose
    from torchstereo.engine.grid import build_points

    overrides = [f"size={size}", f"n_images={n_images}", f"seed={seed}", "report_at=[]"]
    cfg = compose([experiment, *overrides])
    point = build_points(cfg)[0]
    if not point.observer.display.is_identity:
        raise ValueError(f"{name}: the convergence study assumes the identity display")
    return cfg, point

"""Where ``speed-vs-error`` meets the observer pipeline of :mod:`torchstereo.runner`, each in
one function: the analytic SNR of a linear S (the ``snr`` part), which forms A K Aᵀ as
:func:`torchstereo.runner.analytic_covariance` does, and an experiment's pipeline built by
:func:`torchstereo.runner.build_pipeline` (the ``convergence`` part)."""

from __future__ import annotations

import torch
from torch import Tensor

from torchstereo.render import Renderer
from torchstereo.stats import snr_theoretical


def analytic_snr(renderer: Renderer, signal: Tensor, covariance: Tensor):
    """SNR of a linear S from K_L = A K Aᵀ and Δ = A s (``snr_theoretical``).

    ``covariance`` is the background's full ``(D·H·W, D·H·W)`` covariance; only the voxels some
    pixel reads enter the product (as in :func:`torchstereo.runner.analytic_covariance`, which
    recomputes K per call and would dominate here).
    """
    matrix = renderer.matrix().coalesce()
    rows, cols = matrix.indices()
    voxels, local = torch.unique(cols, return_inverse=True)
    a_sub = torch.zeros(matrix.shape[0], voxels.numel(), dtype=torch.float64)
    a_sub.index_put_((rows, local), matrix.values(), accumulate=True)
    k_sub = covariance.index_select(0, voxels).index_select(1, voxels)
    delta = a_sub @ signal.reshape(-1).double().index_select(0, voxels)
    return snr_theoretical(delta, a_sub @ k_sub @ a_sub.T)


def experiment_pipeline(name: str, experiment: str, *, size: int, n_images: int, seed: int):
    """The composed config and the pipeline of ``experiment`` (a Hydra override such as
    ``experiment=stereo_v_white``) at ``size``³ with ``n_images`` per class and no report
    points; ``name`` labels the error raised unless its display is the identity."""
    from torchstereo.config import compose
    from torchstereo.display import Identity
    from torchstereo.runner import build_pipeline

    overrides = [f"size={size}", f"n_images={n_images}", f"seed={seed}", "report_at=[]"]
    cfg = compose([experiment, *overrides])
    pipe = build_pipeline(cfg)
    if not isinstance(pipe.display, Identity):
        raise ValueError(f"{name}: the convergence study assumes the identity display")
    return cfg, pipe

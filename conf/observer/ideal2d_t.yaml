# @package _global_
# Ideal2D_T: as Ideal2D_E, with the theoretically known covariance (white noise: σ² I; lumpy:
# the analytic covariance pushed through S, A K Aᵀ). No image is sampled.
defaults:
  - override /render: slice
  - override /signal: gaussian2d
  - override /estimator: theoretical

observer:
  name: Ideal2D_T        # the observer's name in logs, results and folder names
                         #   allowed: any string

# @package _global_
# Stereo_2D (Eq. 28): α = 1 absorption, two orthographic cameras, β = 0, the Ideal2D_T signal
# in both views; a validation observer that must reproduce Ideal2D_T (section 3.1).
defaults:
  - override /render: absorption
  - override /signal: gaussian2d
  - override /estimator: known_difference

observer:
  name: Stereo_2D        # the observer's name in logs, results and folder names
                         #   allowed: any string
render:
  n_cameras: 2
  beta: 0.0
  alpha: 1.0

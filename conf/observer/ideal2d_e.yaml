# @package _global_
# Ideal2D_E (Eq. 18–19): the middle slice of the volume (as the ssCHO of Platiša et al. and the
# paper do), a known 2D Gaussian signal of variance 4, the covariance estimated from the
# signal-absent images.
defaults:
  - override /render: slice
  - override /signal: gaussian2d
  - override /estimator: known_difference

observer:
  name: Ideal2D_E        # the observer's name in logs, results and folder names
                         #   allowed: any string

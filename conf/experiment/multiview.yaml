# @package _global_
# An 8-view autostereoscopic display: 8 orthographic cameras spread evenly over β = 30°,
# p = 8 × 32² = 8,192 (two 0.5 GB covariances: within max_covariance_gb, checked up front).
defaults:
  - override /observer: stereo_v
  - override /background: white

observer:
  name: MultiView
n_images: 10000
render:
  n_cameras: 8
  beta: 30.0

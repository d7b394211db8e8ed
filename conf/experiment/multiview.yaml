# @package _global_
# An 8-view autostereoscopic display: 8 orthographic cameras spread evenly over β = 30°,
# p = 8 × 32² = 8,192: two 0.5 GB covariances and the estimate's working set, about 4.3 GB of
# float64 matrices in all (checked up front against max_covariance_gb).
defaults:
  - override /observer: stereo_v
  - override /background: white

observer:
  name: MultiView
n_images: 10000
max_covariance_gb: 5.0
render:
  n_cameras: 8
  beta: 30.0

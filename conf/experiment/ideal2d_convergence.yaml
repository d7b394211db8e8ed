# @package _global_
# Paper Fig. 6: Ideal2D_E converging to Ideal2D_T as the number of white-noise images grows.
# One run keeps the estimate at each count in /convergence of results.h5.
defaults:
  - override /observer: ideal2d_e
  - override /background: white

n_images: 160000
batch_size: 1000
report_at: [2000, 4000, 8000, 16000, 32000, 64000, 128000, 160000]

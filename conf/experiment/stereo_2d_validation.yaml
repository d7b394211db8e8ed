# @package _global_
# Paper Fig. 8: Stereo_2D(β = 0) reproduces Ideal2D_T on white noise (compare with
# `python -m torchstereo observer=ideal2d_t`).
defaults:
  - override /observer: stereo_2d
  - override /background: white

n_images: 30000

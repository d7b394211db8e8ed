# @package _global_
# Paper Fig. 10 in one pass per background: Stereo_V at β ∈ {0, 10, 20, 30} × a′ ∈ {0.05 … 0.09},
# 30,000 + 30,000 images per point, the images of each class generated once and shared by every
# point (results identical to 20 separate runs; differences between points are paired).
# `python -m torchstereo -m experiment=fig10` runs white noise and lumpy backgrounds.
defaults:
  - override /observer: stereo_v
  - override /background: white

n_images: 30000
checkpoint_every: 20
sweep:
  beta: [0.0, 10.0, 20.0, 30.0]
  amplitude: [0.05, 0.06, 0.07, 0.08, 0.09]

hydra:
  sweeper:
    params:
      background: white,lumpy

# @package _global_
# Paper Fig. 11: K′ of Stereo_V(β) for white noise and lumpy backgrounds.
# `python -m torchstereo -m experiment=kprime` runs the 2 × 4 grid; K′ is in results.h5.
defaults:
  - override /observer: stereo_v
  - override /background: white

n_images: 30000
render:
  beta: 30.0

hydra:
  sweeper:
    params:
      background: white,lumpy
      render.beta: 0,10,20,30

# @package _global_
# Paper Fig. 10 (lumpy): Stereo_V with MIP, 30,000 + 30,000 images, 32³ lumpy volumes.
# `python -m torchstereo experiment=stereo_v_lumpy` runs β = 30°, a′ = 0.07;
# `python -m torchstereo -m experiment=stereo_v_lumpy` sweeps β over 0, 10, 20, 30.
defaults:
  - override /observer: stereo_v
  - override /background: lumpy

n_images: 30000
render:
  beta: 30.0
signal:
  amplitude: 0.07

hydra:
  sweeper:
    params:
      render.beta: 0,10,20,30

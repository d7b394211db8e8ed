# @package _global_
# Stereo_V (white noise, β = 10°, a′ = 0.07) against display crosstalk between the eyes.
# `python -m torchstereo -m experiment=display_crosstalk`
defaults:
  - override /observer: stereo_v
  - override /background: white
  - override /display: crosstalk

n_images: 10000
render:
  beta: 10.0
hydra:
  sweeper:
    params:
      display.left_to_right: 0.0,0.02,0.05,0.1,0.2,0.5

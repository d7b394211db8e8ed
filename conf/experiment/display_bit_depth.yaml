# @package _global_
# Stereo_V (white noise, β = 10°, a′ = 0.07) against the display's bit depth.
# `python -m torchstereo -m experiment=display_bit_depth`
defaults:
  - override /observer: stereo_v
  - override /background: white
  - override /display: quantize

n_images: 10000
render:
  beta: 10.0
hydra:
  sweeper:
    params:
      display.bits: 4,5,6,8,10

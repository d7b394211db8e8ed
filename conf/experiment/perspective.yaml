# @package _global_
# Stereo_V with perspective rays (Eq. 12) instead of orthographic ones (Eq. 13); the default
# camera distance and field of view are documented in torchstereo.render.Rig.
defaults:
  - override /observer: stereo_v
  - override /background: white

n_images: 10000
render:
  beta: 10.0
  projection: perspective

# @package _global_
# The anthropomorphic stereo observer of the paper's discussion: a human stereo angle (8°),
# dense DOG channels tuned to contrast sensitivity on each view, internal noise, lumpy volumes.
defaults:
  - override /observer: stereo_v
  - override /background: lumpy
  - override /channels: dense_dog

observer:
  name: Anthropomorphic
n_images: 10000
render:
  beta: 8.0
channels:
  internal_noise_std: 0.05

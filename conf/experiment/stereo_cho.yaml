# @package _global_
# A stereo channelized Hotelling observer: 10 Laguerre–Gauss channels per view (p = 20) on
# MIP stereo pairs; `-m experiment=stereo_cho render.beta=0,10,20,30` compares angles.
defaults:
  - override /observer: stereo_v
  - override /background: lumpy
  - override /channels: laguerre_gauss

observer:
  name: Stereo_CHO
n_images: 5000
render:
  beta: 30.0

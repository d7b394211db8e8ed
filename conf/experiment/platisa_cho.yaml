# @package _global_
# The volumetric channelized Hotelling observers of Platiša et al. (JOSA A 2011) on full 32³
# lumpy volumes seen slice by slice (render=volume: the views are the 32 slices) with white
# display noise (std 0.01 data units, 0.29 × the lumpy std), 10 LG channels of width 8:
# `python -m torchstereo -m experiment=platisa_cho channels=sscho,mscho_a,mscho_b,mscho_c,vcho`
# (p = 10, 32, 32, 320, 10; msCHO_a/b first fit their slice templates on 2,000 independent
# images per class). `background=white display=identity estimator=theoretical` gives exact values.
# Without the display noise the smooth lumpy covariance is numerically singular at high
# spatial frequencies and the SNRs depend on the pseudo-inverse tolerance.
defaults:
  - override /observer: ideal3d
  - override /background: lumpy
  - override /display: noise
  - override /estimator: unknown_means
  - override /channels: vcho

observer:
  name: Platisa_CHO
signal:
  amplitude: 0.01
n_images: 5000

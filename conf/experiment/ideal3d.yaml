# @package _global_
# Ideal3D on the central 8³ voxels of white-noise volumes (p = 512), known 3D signal; the full
# 32³ vector (p = 32,768) is refused unless the analytic path is chosen:
# `python -m torchstereo observer=ideal3d estimator=theoretical roi=null`.
defaults:
  - override /observer: ideal3d
  - override /background: white

roi: 8
n_images: 5000

# @package _global_
# Stereo_V (Eq. 20–21): MIP of the volume seen by two orthographic cameras at ±β/2 about y;
# L = Lˡ ⊕ Lʳ; the signal difference is estimated from the two classes.
defaults:
  - override /render: mip
  - override /signal: gaussian3d
  - override /estimator: unknown_means

observer:
  name: Stereo_V         # the observer's name in logs, results and folder names
                         #   allowed: any string

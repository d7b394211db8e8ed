# @package _global_
# Ideal3D (Fig. 1, the vCHO's data without channels, Eq. 5): every slice, known 3D signal.
# At 32³ the data vector has p = 32,768 (an 8.6 GB covariance): set a region of interest
# (roi=8 keeps the central 8³ voxels) or use the analytic path (estimator=theoretical).
defaults:
  - override /render: volume
  - override /signal: gaussian3d
  - override /estimator: known_difference

observer:
  name: Ideal3D          # the observer's name in logs, results and folder names
                         #   allowed: any string

# Front-to-back absorption (Eq. 15–16) with constant opacity; α = 1 shows the first voxel hit.
defaults:
  - mip
  - _self_
method: absorption
alpha: 1.0

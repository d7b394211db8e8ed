# Front-to-back absorption (Eq. 15–16) with constant opacity; α = 1 shows the first voxel hit.
defaults:
  - mip
  - _self_
method: absorption       # the rendering x: maximum or minimum intensity projection, absorption, one
                         # slice, every slice
                         #   allowed: mip | minip | absorption | slice | volume
alpha: 1.0               # absorption opacity per voxel (1: the first voxel hit)
                         #   allowed: (0, 1]

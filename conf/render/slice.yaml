# One slice of the volume (ssCHO / Ideal2D, paper section 2.1): the middle one by default.
defaults:
  - mip
  - _self_
method: slice
n_cameras: 1

# One slice of the volume (ssCHO / Ideal2D, paper section 2.1): the middle one by default.
defaults:
  - mip
  - _self_
method: slice            # the rendering x: maximum or minimum intensity projection, absorption, one
                         # slice, every slice
                         #   allowed: mip | minip | absorption | slice | volume
n_cameras: 1             # Ω2, number of cameras
                         #   unit: cameras; allowed: integer ≥ 1 (1 needs beta = 0)

# Every slice of the volume as its own view (Ideal3D, the vCHO's data, Eq. 5).
defaults:
  - mip
  - _self_
method: volume           # the rendering x: maximum or minimum intensity projection, absorption, one
                         # slice, every slice
                         #   allowed: mip | minip | absorption | slice | volume
n_cameras: 1             # Ω2, number of cameras
                         #   unit: cameras; allowed: integer ≥ 1 (1 needs beta = 0)

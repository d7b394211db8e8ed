# Every slice of the volume as its own view (Ideal3D, the vCHO's data, Eq. 5).
defaults:
  - mip
  - _self_
method: volume
n_cameras: 1

# @package _global_
# Observers on your own volumes: the stored volumes are the signal-absent class and, with the
# signal added, the signal-present class (the file is split in two disjoint halves, so the
# classes are independent). Stereo CHO on MIP stereo pairs (10 LG channels per view, p = 20):
# channels keep the number of images needed small, as stored data sets are.
#   python -m torchstereo experiment=user_volumes background.path=volumes.h5 n_images=3000
# (n_images <= half the volumes in the file; `python -m torchstereo.volumes` writes such a file
# from any simulated background).
defaults:
  - override /observer: stereo_v
  - override /background: file
  - override /channels: laguerre_gauss

observer:
  name: User_Volumes
background:
  standardize: true        # zero mean, unit standard deviation over the whole file
signal:
  units: data
  amplitude: 1.0           # in units of the data's standard deviation (standardize=true)
# (the default pseudo-inverse rule, the structural rank, keeps every channel of textured data,
# whose channel outputs differ in variance by more than 10⁴)
n_images: 3000
render:
  beta: 30.0

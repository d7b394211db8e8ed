# Your own volumes (.npy, .npz, HDF5; NIfTI with nibabel) as the background: stored volume i is
# image i; `streams` splits the file between the signal-absent and signal-present classes.
_target_: torchstereo.volumes.FileVolumes
path: ???
dataset: null
size: ${size}
streams: 2
standardize: false

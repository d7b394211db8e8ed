# Your own volumes (.npy, .npz, HDF5; NIfTI with nibabel) as the background: stored volume i is
# image i; `streams` splits the file between the signal-absent and signal-present classes.
_target_: torchstereo.volumes.FileVolumes  # the volume class Hydra instantiates
                                           #   allowed: a class name
path: ???                # the file of volumes (.npy, .npz, .h5, .nii)
                         #   unit: path; allowed: an existing file (required)
dataset: null            # the array or HDF5 dataset to read (null: the only one)
                         #   allowed: null or a name in the file
size: ${size}            # volume edge (the run's `size`)
                         #   unit: voxels; allowed: as `size`
streams: 2               # disjoint blocks the file is split into (one per class)
                         #   unit: blocks; allowed: integer ≥ 1
standardize: false       # subtract the file's grand mean, divide by its standard deviation
                         #   allowed: true | false

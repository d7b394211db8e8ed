# Gaussian white noise N(mean, std²), iid per voxel (paper section 2.4: N(0, 1)).
_target_: torchstereo.volumes.WhiteNoise  # the volume class Hydra instantiates
                                          #   allowed: a class name
size: ${size}            # volume edge (the run's `size`)
                         #   unit: voxels; allowed: as `size`
mean: 0.0                # mean of the noise
                         #   unit: data units; allowed: finite number
std: 1.0                 # standard deviation σ of the noise
                         #   unit: data units; allowed: number > 0
rng: mt19937             # white noise: mt19937 (per-volume generators on the CPU, the published
                         # streams) or philox (counter-based Philox4x32-10 normals made on the
                         # device)
                         #   unit: —; allowed: mt19937, philox

# Clustered lumpy background (Bochud, Abbey & Eckstein 1999) in 3D; parameter names as in that
# paper, defaults scaled to a 32³ cube (see torchstereo.volumes.ClusteredLumpy).
_target_: torchstereo.volumes.ClusteredLumpy  # the volume class Hydra instantiates
                                              #   allowed: a class name
size: ${size}            # volume edge (the run's `size`)
                         #   unit: voxels; allowed: as `size`
k_bar: 10                # mean number of clusters K̄
                         #   unit: clusters; allowed: number ≥ 0
n_bar: 20                # mean number of blobs per cluster N̄
                         #   unit: blobs; allowed: number ≥ 0
lx: 5.0                  # blob length Lx
                         #   unit: voxels; allowed: number > 0
ly: 2.0                  # blob length Ly
                         #   unit: voxels; allowed: number > 0
lz: 2.0                  # blob length Lz
                         #   unit: voxels; allowed: number > 0
alpha: 2.1               # blob profile α of exp(−α·|r|^β / L)
                         #   allowed: number > 0
beta: 0.5                # blob profile exponent β
                         #   allowed: number > 0
sigma: 3.0               # spread σ of the blobs around their cluster centre, per axis
                         #   unit: voxels; allowed: number > 0
amplitude: 1.0           # blob amplitude
                         #   unit: data units; allowed: finite number
padding: null            # margin around the cube where lump centres may fall (null: 12 × the lump
                         # variance)
                         #   unit: voxels; allowed: null or number ≥ 0

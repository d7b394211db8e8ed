# Rolland–Barrett lumpy background (paper section 2.4): 800 lumps of variance 3 and amplitude
# 0.03 on the display scale (0.239 data units), padding 12 × the lump variance per side.
_target_: torchstereo.volumes.Lumpy  # the volume class Hydra instantiates
                                     #   allowed: a class name
size: ${size}            # volume edge (the run's `size`)
                         #   unit: voxels; allowed: as `size`
n_lumps: 800             # mean number of lumps in the padded volume
                         #   unit: lumps; allowed: number ≥ 0 (an integer when poisson is false)
lump_variance: 3.0       # variance σ² of each Gaussian lump
                         #   unit: voxels²; allowed: number > 0
lump_amplitude: 0.2390625  # amplitude of each lump (the paper: 0.03 on the display scale, 0.239
                           # data units)
                           #   unit: data units; allowed: finite number
padding: null            # margin around the cube where lump centres may fall (null: 12 × the lump
                         # variance)
                         #   unit: voxels; allowed: null or number ≥ 0
poisson: false           # draw the lump count from a Poisson law (true) or fix it (false)
                         #   allowed: true | false

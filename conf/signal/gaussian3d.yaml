# 3D Gaussian spot added to the voxels before S (Stereo_V: variance 3; paper section 3.2).
_target_: torchstereo.config.make_signal  # the factory Hydra calls
                                          #   allowed: torchstereo.config.make_signal |
                                          #     torchstereo.images.InDataSignal
kind: gaussian3d         # 3D spot in the voxels (before S) or 2D spot in each view
                         #   allowed: gaussian3d | gaussian2d
amplitude: 0.07          # a′ on the paper's display scale (0–1 of 8 bits); see `units`
                         #   unit: display scale (0–1 of 8 bits) or data units; allowed: finite
                         #     number
units: display           # the scale of amplitude: display (a′ · 255 / 32 data units) or data
                         #   allowed: display | data
variance: 3.0            # variance of the Gaussian spot
                         #   unit: voxels² (pixels² in 2D); allowed: number > 0
center: null             # centre of the spot (null: the centre of the volume or view)
                         #   unit: voxels (pixels in 2D); allowed: null or one coordinate per axis
size: ${size}            # volume edge (the run's `size`)
                         #   unit: voxels; allowed: as `size`

# 3D Gaussian spot added to the voxels before S (Stereo_V: variance 3; paper section 3.2).
_target_: torchstereo.config.make_signal
kind: gaussian3d
amplitude: 0.07          # a′ on the paper's display scale (0–1 of 8 bits); see `units`
units: display           # display | data
variance: 3.0
center: null             # cube centre
size: ${size}

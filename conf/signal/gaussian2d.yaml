# 2D Gaussian spot of variance 4 added to each rendered view (the paper's Ideal2D and Stereo_2D
# validation uses the middle-slice 2D signal, section 3.1).
_target_: torchstereo.config.make_signal
kind: gaussian2d
amplitude: 0.05          # a′ on the paper's display scale; see `units`
units: display
variance: 4.0
center: null
size: ${size}

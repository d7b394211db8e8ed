# A full emulated stereo display: 8-bit quantisation, DICOM GSDF luminance (cd/m², ambient light
# included), 2% symmetric crosstalk, and luminance-dependent display noise.
_target_: torchstereo.display.Compose  # the display operator class Hydra instantiates
                                       #   allowed: a class name
ops:                     # display operators applied in order (each a `_target_` node)
                         #   allowed: list of display operators
  - _target_: torchstereo.display.Quantize
    bits: 8
  - _target_: torchstereo.display.GSDF
    l_min: 0.5
    l_max: 300.0
    ambient: 0.5
    bits: 8
  - _target_: torchstereo.display.Crosstalk
    left_to_right: 0.02
  - _target_: torchstereo.display.DisplayNoise
    std: 0.5
    relative: 0.01

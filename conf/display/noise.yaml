# Additive white display noise N(0, std²) on every displayed pixel (data units), independent per
# image: the measurement noise that keeps smooth backgrounds' covariances well conditioned.
_target_: torchstereo.display.DisplayNoise
std: 0.01
relative: 0.0

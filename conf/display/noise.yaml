# Additive white display noise N(0, std²) on every displayed pixel (data units), independent per
# image: the measurement noise that keeps smooth backgrounds' covariances well conditioned.
_target_: torchstereo.display.DisplayNoise  # the display operator class Hydra instantiates
                                            #   allowed: a class name
std: 0.01                # absolute floor of the display noise standard deviation
                         #   unit: data units; allowed: number ≥ 0
relative: 0.0            # noise standard deviation per unit of |L|
                         #   allowed: number ≥ 0

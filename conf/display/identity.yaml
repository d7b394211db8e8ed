# Display operator T = identity (Eq. 17): full transfer from g′ to luminance L.
_target_: torchstereo.display.Identity  # the display operator class Hydra instantiates
                                        #   allowed: a class name

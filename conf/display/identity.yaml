# Display operator T = identity (Eq. 17): full transfer from g′ to luminance L.
_target_: torchstereo.display.Identity

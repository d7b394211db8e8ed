# S = I: the given images are the displayed views (stereo pairs, view sets, slices, 2D images).
_target_: torchstereo.images.GivenViews
layout: ${images.layout}

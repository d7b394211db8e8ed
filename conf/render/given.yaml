# S = I: the given images are the displayed views (stereo pairs, view sets, slices, 2D images).
_target_: torchstereo.images.GivenViews  # the factory Hydra calls
                                         #   allowed: torchstereo.config.make_renderer |
                                         #     torchstereo.images.GivenViews
layout: ${images.layout}  # volumes: the given views are slices (Platiša designs, 3-D roi)
                          #   allowed: null | images | views | volumes

# The signal of given images is in the signal-present class already. values: null (Δ
# estimated from the class means) or the known Δ (a .npy image or item, or a signal config).
_target_: torchstereo.images.InDataSignal  # the factory Hydra calls
                                           #   allowed: torchstereo.config.make_signal |
                                           #     torchstereo.images.InDataSignal
values: ${images.signal}  # the known Δ of given images (images.signal)
                          #   unit: data units; allowed: null (estimated from the class means), or a
                          #     .npy image (H, W) or item

# The signal of given images is in the signal-present class already. values: null (Δ
# estimated from the class means) or the known Δ (a .npy image or item, or a signal config).
_target_: torchstereo.images.InDataSignal
values: ${images.signal}

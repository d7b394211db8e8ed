# Float → integer gray levels (the paper's GPU step): data shown as gray_offset + gray_scale·x
# (null: 128 + 32·x at 8 bits, scaled with the bit depth), rounded and clipped to [0, 2^bits − 1].
_target_: torchstereo.display.Quantize
bits: 8
gray_offset: null
gray_scale: null
rounding: nearest

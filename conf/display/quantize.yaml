# Float → integer gray levels (the paper's GPU step): data shown as gray_offset + gray_scale·x
# (null: 128 + 32·x at 8 bits, scaled with the bit depth), rounded and clipped to [0, 2^bits − 1].
_target_: torchstereo.display.Quantize  # the display operator class Hydra instantiates
                                        #   allowed: a class name
bits: 8                  # bit depth of the gray levels
                         #   unit: bits; allowed: integer in [1, 16]
gray_offset: null        # gray level of data value 0 (null: 128 at 8 bits)
                         #   unit: gray levels; allowed: null or [0, 2^bits − 1]
gray_scale: null         # gray levels per data unit (null: 32 at 8 bits)
                         #   unit: gray levels; allowed: null or number > 0
rounding: nearest        # how data become integer levels
                         #   allowed: nearest | truncate

# Crosstalk between the eyes (L′ = (1 − c)·L + c·R): leakage left→right and right→left
# (right_to_left: null = symmetric), or a per-pixel map file (.npy [H, W] or [2, H, W], .csv).
_target_: torchstereo.display.Crosstalk  # the display operator class Hydra instantiates
                                         #   allowed: a class name
left_to_right: 0.02      # leakage c of the left image into the right eye
                         #   unit: fraction; allowed: [0, 1]
right_to_left: null      # leakage of the right image into the left eye (null: as left_to_right)
                         #   unit: fraction; allowed: null or [0, 1]
map_path: null           # per-pixel crosstalk maps (.npy [H, W] or [2, H, W], .csv)
                         #   unit: path; allowed: null or an existing file

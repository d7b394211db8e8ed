# Crosstalk between the eyes (L′ = (1 − c)·L + c·R): leakage left→right and right→left
# (right_to_left: null = symmetric), or a per-pixel map file (.npy [H, W] or [2, H, W], .csv).
_target_: torchstereo.display.Crosstalk
left_to_right: 0.02
right_to_left: null
map_path: null

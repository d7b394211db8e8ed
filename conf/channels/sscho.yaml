# ssCHO (Platiša et al. 2011): 2D Laguerre–Gauss channels on the central slice of the volume
# (render=volume: the views are the slices); p = n_channels.
_target_: torchstereo.config.PlatisaSpec
design: ss
n_channels: 10
width: 8.0               # LG width a, pixels

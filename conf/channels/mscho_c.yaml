# msCHO_c (Platiša et al. 2011): one Hotelling observer on the concatenated 2D channel outputs
# of every slice (no slice scores); p = n_channels × slices.
_target_: torchstereo.config.PlatisaSpec
design: msc
n_channels: 10
width: 8.0
n_depth_channels: null   # an int M: M 1D LG depth channels instead (p = n_channels × M)

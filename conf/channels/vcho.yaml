# vCHO (Platiša et al. 2011): 3D Laguerre–Gauss channels over the volume; p = n_channels.
_target_: torchstereo.config.PlatisaSpec
design: v
n_channels: 10
width: 8.0

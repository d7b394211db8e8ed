# Stereo CHO: the same 2D Laguerre–Gauss channels on every view (p = views × n_channels).
_target_: torchstereo.config.ChannelSpec
kind: laguerre_gauss
n_channels: 10
width: 8.0               # LG width a, pixels
internal_noise_std: 0.0

# Anthropomorphic channels: dense difference-of-Gaussians (Abbey & Barrett 2001) on every view,
# with internal noise on the channel outputs.
_target_: torchstereo.config.ChannelSpec
kind: dense_dog
n_channels: 10
width: 8.0               # unused by dense_dog
internal_noise_std: 0.0

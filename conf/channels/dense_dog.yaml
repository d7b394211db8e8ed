# Anthropomorphic channels: dense difference-of-Gaussians (Abbey & Barrett 2001) on every view,
# with internal noise on the channel outputs.
_target_: torchstereo.config.ChannelSpec  # the channel specification Hydra instantiates
                                          #   allowed: ChannelSpec | PlatisaSpec
kind: dense_dog          # the channel family
                         #   allowed: laguerre_gauss | dense_dog | gabor | sparse_dog
n_channels: 10           # channels per view (per slice for the Platiša designs)
                         #   unit: channels; allowed: integer ≥ 1
width: 8.0               # Laguerre–Gauss width a (unused by the other kinds); auto: LCD_CT's
                         # rule a = 2/3 × the signal's diameter (a Gaussian of variance v:
                         # diameter 4√v), ChannelSpec.for_signal
                         #   unit: pixels; allowed: number > 0, or auto (laguerre_gauss)
internal_noise_std: 0.0  # standard deviation of the internal noise added to every channel output
                         #   unit: channel output units; allowed: number ≥ 0

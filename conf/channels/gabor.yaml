# LCD_CT's Gabor channels on every view: octave bands below f_max × orientations × phases.
_target_: torchstereo.config.ChannelSpec  # the channel specification Hydra instantiates
                                          #   allowed: ChannelSpec | PlatisaSpec
kind: gabor              # the channel family
                         #   allowed: laguerre_gauss | dense_dog | gabor | sparse_dog
n_channels: 16           # channels per view (per slice for the Platiša designs); gabor:
                         # n_bands × n_orientations × number of phases
                         #   unit: channels; allowed: integer ≥ 1
n_bands: 4               # octave bands [f_max/2^(b+1), f_max/2^b], b = 0 … n_bands − 1
                         #   unit: octave bands; allowed: integer ≥ 1 (gabor)
n_orientations: 4        # θ_k = kπ/n_orientations
                         #   unit: orientations; allowed: integer ≥ 1 (gabor)
phases: [0.0]            # phase φ of every channel
                         #   unit: radians; allowed: non-empty list of numbers (gabor)
f_max: 0.125             # upper edge of the first band, cycles/pixel
                         #   unit: cycles/pixel; allowed: (0, 0.5] (gabor)
internal_noise_std: 0.0  # standard deviation of the internal noise added to every channel output
                         #   unit: channel output units; allowed: number ≥ 0

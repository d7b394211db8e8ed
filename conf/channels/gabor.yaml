# LCD_CT's Gabor channels on every view: octave bands below f_max × orientations × phases.
_target_: torchstereo.config.ChannelSpec
kind: gabor
n_channels: 16           # n_bands × n_orientations × number of phases
n_bands: 4               # octave bands [f_max/2^(b+1), f_max/2^b], b = 0 … n_bands − 1
n_orientations: 4        # θ_k = kπ/n_orientations
phases: [0.0]            # phase φ of every channel
f_max: 0.125             # upper edge of the first band, cycles/pixel
internal_noise_std: 0.0

# LCD_CT's sparse difference-of-Gaussians channels (Abbey & Barrett 2001) on every view.
_target_: torchstereo.config.ChannelSpec  # the channel specification Hydra instantiates
                                          #   allowed: ChannelSpec | PlatisaSpec
kind: sparse_dog         # the channel family
                         #   allowed: laguerre_gauss | dense_dog | gabor | sparse_dog
n_channels: 3            # channels per view (per slice for the Platiša designs)
                         #   unit: channels; allowed: integer ≥ 1
sigma0: 0.015            # σ of the first channel's profiles (null: the kind's published value);
                         # σ_j = σ₀α^(j−1)
                         #   unit: cycles/pixel; allowed: null or number > 0 (sparse_dog, dense_dog)
alpha: 2.0               # ratio of successive σ_j
                         #   allowed: null or number > 1 (sparse_dog, dense_dog)
q: 2.0                   # ratio of the two Gaussians' widths in a channel
                         #   allowed: null or number > 1 (sparse_dog, dense_dog)
sampling: dft            # dft: LCD_CT's periodic channels; analytic: the continuous ones
                         #   allowed: dft | analytic (sparse_dog)
internal_noise_std: 0.0  # standard deviation of the internal noise added to every channel output
                         #   unit: channel output units; allowed: number ≥ 0

# LCD_CT's sparse difference-of-Gaussians channels (Abbey & Barrett 2001) on every view.
_target_: torchstereo.config.ChannelSpec
kind: sparse_dog
n_channels: 3
sigma0: 0.015            # σ₁ of the channel profiles, cycles/pixel (σ_j = σ₀α^(j−1))
alpha: 2.0               # ratio of successive σ_j
q: 2.0                   # ratio of the two Gaussians' widths in a channel
sampling: dft            # dft: LCD_CT's periodic channels; analytic: the continuous ones
internal_noise_std: 0.0

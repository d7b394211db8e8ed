# msCHO_b (Platiša et al. 2011): the central slice's 2D CHO template applied on every slice,
# then a Hotelling observer on the slice scores; p = slices. Templates fitted as for msCHO_a.
_target_: torchstereo.config.PlatisaSpec
design: msb
n_channels: 10
width: 8.0
n_train: 2000
templates: null          # null: fitted by the training pass; or your own [slices, n_channels]

# msCHO_a (Platiša et al. 2011, after Chen et al. 2002): a 2D CHO template for each slice
# position, then a Hotelling observer on the slice scores; p = slices. The templates are fitted
# first on n_train images per class from separate streams (stored as slice_templates in results.h5).
_target_: torchstereo.config.PlatisaSpec
design: msa
n_channels: 10
width: 8.0
n_train: 2000
templates: null          # null: fitted by the training pass; or your own [slices, n_channels]

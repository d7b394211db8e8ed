# msCHO_a (Platiša et al. 2011, after Chen et al. 2002): a 2D CHO template for each slice
# position, then a Hotelling observer on the slice scores; p = slices. The templates are fitted
# first on n_train images per class from separate streams (<run dir>/train).
_target_: torchstereo.config.PlatisaSpec
design: msa
n_channels: 10
width: 8.0
n_train: 2000
templates: null          # filled in by the training pass

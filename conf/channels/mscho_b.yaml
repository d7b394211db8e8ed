# msCHO_b (Platiša et al. 2011): the central slice's 2D CHO template applied on every slice,
# then a Hotelling observer on the slice scores; p = slices. Templates fitted as for msCHO_a.
_target_: torchstereo.config.PlatisaSpec  # the channel specification Hydra instantiates
                                          #   allowed: ChannelSpec | PlatisaSpec
design: msb              # the Platiša CHO design
                         #   allowed: ss | msa | msb | msc | v
n_channels: 10           # channels per view (per slice for the Platiša designs)
                         #   unit: channels; allowed: integer ≥ 1
width: 8.0               # Laguerre–Gauss width a (unused by the other kinds); auto: LCD_CT's
                         # rule a = 2/3 × the signal's diameter (a Gaussian of variance v:
                         # diameter 4√v), ChannelSpec.for_signal
                         #   unit: pixels; allowed: number > 0, or auto (laguerre_gauss)
n_train: 2000            # training images per class for the slice templates
                         #   unit: images; allowed: integer ≥ 2
templates: null          # null: fitted by the training pass; or your own [slices, n_channels]
                         #   allowed: null or [slices, n_channels] numbers

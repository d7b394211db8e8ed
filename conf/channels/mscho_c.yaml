# msCHO_c (Platiša et al. 2011): one Hotelling observer on the concatenated 2D channel outputs
# of every slice (no slice scores); p = n_channels × slices.
_target_: torchstereo.config.PlatisaSpec  # the channel specification Hydra instantiates
                                          #   allowed: ChannelSpec | PlatisaSpec
design: msc              # the Platiša CHO design
                         #   allowed: ss | msa | msb | msc | v
n_channels: 10           # channels per view (per slice for the Platiša designs)
                         #   unit: channels; allowed: integer ≥ 1
width: 8.0               # Laguerre–Gauss width a (unused by the other kinds); auto: LCD_CT's
                         # rule a = 2/3 × the signal's diameter (a Gaussian of variance v:
                         # diameter 4√v), ChannelSpec.for_signal
                         #   unit: pixels; allowed: number > 0, or auto (laguerre_gauss)
n_depth_channels: null   # an int M: M 1D LG depth channels instead (p = n_channels × M)
                         #   unit: channels; allowed: null or integer ≥ 1 (design msc only)

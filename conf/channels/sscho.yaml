# ssCHO (Platiša et al. 2011): 2D Laguerre–Gauss channels on the central slice of the volume
# (render=volume: the views are the slices); p = n_channels.
_target_: torchstereo.config.PlatisaSpec  # the channel specification Hydra instantiates
                                          #   allowed: ChannelSpec | PlatisaSpec
design: ss               # the Platiša CHO design
                         #   allowed: ss | msa | msb | msc | v
n_channels: 10           # channels per view (per slice for the Platiša designs)
                         #   unit: channels; allowed: integer ≥ 1
width: 8.0               # Laguerre–Gauss width a (unused by the other kinds); auto: LCD_CT's
                         # rule a = 2/3 × the signal's diameter (a Gaussian of variance v:
                         # diameter 4√v), ChannelSpec.for_signal
                         #   unit: pixels; allowed: number > 0, or auto (laguerre_gauss)

# Rolland–Barrett lumpy background (paper section 2.4): 800 lumps of variance 3 and amplitude
# 0.03 on the display scale (0.239 data units), padding 12 × the lump variance per side.
_target_: torchstereo.volumes.Lumpy
size: ${size}
n_lumps: 800
lump_variance: 3.0
lump_amplitude: 0.2390625  # 0.03 · 255 / 32
padding: null
poisson: false

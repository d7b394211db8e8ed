# Clustered lumpy background (Bochud, Abbey & Eckstein 1999) in 3D; parameter names as in that
# paper, defaults scaled to a 32³ cube (see torchstereo.volumes.ClusteredLumpy).
_target_: torchstereo.volumes.ClusteredLumpy
size: ${size}
k_bar: 10
n_bar: 20
lx: 5.0
ly: 2.0
lz: 2.0
alpha: 2.1
beta: 0.5
sigma: 3.0
amplitude: 1.0
padding: null

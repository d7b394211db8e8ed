# Gaussian white noise N(mean, std²), iid per voxel (paper section 2.4: N(0, 1)).
_target_: torchstereo.volumes.WhiteNoise
size: ${size}
mean: 0.0
std: 1.0
rng: mt19937  # or philox: counter-based normals made on the device (GPU runs)

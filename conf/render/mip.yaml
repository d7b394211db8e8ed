# Visualization operator S (Eq. 8): rig Ω (Table 1) and renderer x, w.
_target_: torchstereo.config.make_renderer
method: mip              # mip | minip | absorption | slice | volume
n_cameras: 2             # Ω2
beta: 0.0                # Ω3, stereo angle in degrees (cameras at ±β/2)
axis: [0.0, 1.0, 0.0]    # Ω4
projection: orthographic # orthographic (Eq. 13) | perspective (Eq. 12)
pixel_ratio: 1.0         # Ω1, output pixels per voxel edge
size: ${size}
alpha: 1.0               # absorption opacity per voxel, (0, 1]
backend: plan            # plan | grid_sample
interpolation: null       # null: exact traversal (plan), trilinear (grid_sample) | nearest | trilinear | exact
samples_per_voxel: 1     # sampled interpolation only
slice_index: null        # slice method: null = middle slice
plan_cache: null         # plans slow to build kept across runs: null = ~/.cache/torchstereo/plans | folder | false

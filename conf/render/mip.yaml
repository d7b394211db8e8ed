# Visualization operator S (Eq. 8): rig Ω (Table 1) and renderer x, w.
_target_: torchstereo.config.make_renderer  # the factory Hydra calls
                                            #   allowed: torchstereo.config.make_renderer |
                                            #     torchstereo.images.GivenViews
method: mip              # the rendering x: maximum or minimum intensity projection, absorption, one
                         # slice, every slice
                         #   allowed: mip | minip | absorption | slice | volume
n_cameras: 2             # Ω2, number of cameras
                         #   unit: cameras; allowed: integer ≥ 1 (1 needs beta = 0)
beta: 0.0                # Ω3, stereo angle in degrees (cameras at ±β/2)
                         #   unit: degrees; allowed: [-90, 90]
axis: [0.0, 1.0, 0.0]    # Ω4, rotation axis of the cameras (x, y, z)
                         #   allowed: 3 finite numbers, not all 0 when beta ≠ 0
projection: orthographic  # orthographic (Eq. 13) | perspective (Eq. 12)
                          #   allowed: orthographic | perspective
pixel_ratio: 1.0         # Ω1, output pixels per voxel edge
                         #   unit: pixels per voxel; allowed: number > 0
size: ${size}            # volume edge (the run's `size`)
                         #   unit: voxels; allowed: as `size`
alpha: 1.0               # absorption opacity per voxel (1: the first voxel hit)
                         #   allowed: (0, 1]
backend: plan            # how rays are read: a precomputed ray plan or torch grid_sample
                         #   allowed: plan | grid_sample
interpolation: null      # null: exact traversal (plan) or trilinear (grid_sample)
                         #   allowed: null | exact (plan only) | nearest | trilinear
samples_per_voxel: 1     # samples per voxel along a ray (sampled interpolation only)
                         #   unit: samples; allowed: integer ≥ 1
slice_index: null        # slice method: null = middle slice
                         #   unit: slice; allowed: null or integer in [0, D)
plan_cache: null         # where ray plans slow to build (a large or oblique rig) are kept across
                         # runs (null: $TORCHSTEREO_PLAN_CACHE, else ~/.cache/torchstereo/plans). A
                         # cached plan equals the built one, so the key is not in the run
                         # fingerprint
                         #   unit: folder; allowed: null | a folder | false

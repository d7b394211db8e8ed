# torchstereo: one observer experiment (paper Fig. 4), config → volumes → S → T → moments → SNR.
# Override any key on the command line, e.g. `python -m torchstereo n_images=2000 render.beta=10`.
defaults:
  - background: white
  - signal: gaussian3d
  - render: mip
  - display: identity
  - estimator: unknown_means
  - fabric: default
  - channels: null
  - observer: stereo_v
  - _self_
  - experiment: null
  - override hydra/help: torchstereo   # `--help`, conf/hydra/help/torchstereo.yaml

size: 32                 # volume edge in voxels (int or [D, H, W])
                         #   unit: voxels; allowed: integer ≥ 1, or [D, H, W] of integers ≥ 1
n_images: 30000          # images per class (the paper: 30,000 signal-absent + 30,000 signal-present)
seed: 0                  # volume i of class c depends only on (seed, c, i)
batch_size: 500          # volumes per batch and rank (changes round-off only)
roi: null                # central region of interest: n, [rows, cols] or [slices, rows, cols]
                         #   unit: pixels or voxels; allowed: null, or integers ≥ 1 within the views
roi_center: null         # [row, col]: centre the region of interest (and its channels) there
                         #   unit: pixels; allowed: null, or [row, col] that keeps the roi inside
                         #     the views
max_covariance_gb: 2.0   # refuse, before any work, to build covariances larger than this in all
max_memory_gb: null      # refuse runs whose buffers need more (null: 80% of physical memory)
samples_to_save: 4       # rendered images of each class kept in results.h5 and TensorBoard
log_every: 10000         # images per class between running-SNR points in TensorBoard
report_at: []            # image counts at which the estimate is also kept in /convergence
checkpoint_every: 10     # batches between checkpoints
tensorboard: true
progress: true
resume: true             # continue from the run folder's checkpoint when the config matches
force: false             # recompute even when the run folder holds a finished run
keep_checkpoints: false  # keep <run dir>/checkpoints once the results are written
output_dir: null         # run folder when called as run(cfg) outside the command line
                         #   unit: path; allowed: null (derived from the configuration) or a folder
sweep: null              # {beta: [...], amplitude: [...]}: a grid in one pass over the images
                         #   unit: degrees; display scale; allowed: null, or lists under the keys
                         #     beta, amplitude
paired_blocks: 0         # > 1: also estimate each of this many blocks of images alone (paired gains)
jackknife_blocks: 0      # >= 20: a second pass leaves each of this many blocks out (gain intervals)

hydra:
  run:
    dir: outputs/${observer.name}/${torchstereo_run_name:${hydra.overrides.task}}
  sweep:
    # Named by the sweep's own overrides, so the same -m command resumes or reads back.
    dir: outputs/multirun/${torchstereo_sweep_name:${hydra.overrides.task}}
    subdir: ${torchstereo_run_name:${hydra.overrides.task}}
  callbacks:
    check_sweep:           # every job of a -m sweep is checked before the first one runs
      _target_: torchstereo.engine.sweep.CheckSweep
  job:
    name: torchstereo      # names the log file: <run dir>/torchstereo.log
    chdir: false
    config:
      override_dirname:
        exclude_keys:      # exactly the keys that are not in the fingerprint
          - force
          - resume
          - tensorboard
          - output_dir
          - progress
          - log_every
          - checkpoint_every
          - keep_checkpoints
          - max_memory_gb
          - max_covariance_gb
          - fabric
          - fabric.accelerator
          - fabric.devices
          - fabric.strategy
          - fabric.num_nodes
          - fabric.precision
          - render.plan_cache

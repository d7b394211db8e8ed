# @package _global_
# Observers on your own images: two stacks (signal-absent, signal-present) of 2D images
# (N, H, W), stereo pairs or view sets (N, V, H, W), or volumes (N, D, H, W), in .npy, .npz,
# HDF5, NIfTI, multi-page TIFF or a folder of PNG/TIFF files. Hotelling SNR with its exact
# interval on the training images; decision variables, empirical AUC (Mann-Whitney, DeLong
# interval) and roc.csv on the test images.
#   python -m torchstereo experiment=user_images images.absent=absent.npy images.present=present.npy
defaults:
  - override /background: images
  - override /render: given
  - override /signal: in_data
  - override /estimator: unknown_means

observer:
  name: User_Images
images:
  absent: ???              # the signal-absent images (file, folder or glob)
                           #   unit: path; allowed: a file (.npy, .npz, .h5, .nii, .tif), a folder
                           #     or a glob of PNG/TIFF files (required)
  present: ???             # the signal-present images, same shape
                           #   unit: path; allowed: as images.absent, the same shape (required)
  layout: null             # images | views | volumes; null: (N, H, W) stacks are images
                           #   allowed: null (3-D stacks: images) | images | views | volumes
  dataset: null            # array (.npz) or dataset/group (HDF5) inside both files
                           #   allowed: null (the only one) or a name in both files
  test_absent: null        # signal-absent test images (split=given: absent/present train)
                           #   unit: path; allowed: null, or as images.absent (with test_present)
  test_present: null       # signal-present test images (split=given), the same shape
                           #   unit: path; allowed: null, or as images.present (with test_absent)
  split: null              # holdout | resubstitution (tests the training images) | given; null:
                           # given with test images, else holdout
                           #   allowed: null | holdout | resubstitution | given
  test_fraction: 0.5       # holdout: fraction of each class held out for testing, in (0, 1)
                           #   allowed: number in (0, 1), leaving ≥ 1 test and ≥ 2 training images
  split_index: 0           # holdout: which of the seeded random splits (repeated splits)
                           #   allowed: integer ≥ 0
  signal: null             # known Δ (.npy of one image/item): estimator=known_difference
                           #   unit: data units; allowed: null, or a .npy image (H, W) or item
  auc_interval: delong     # delong | bootstrap (scipy.stats.bootstrap, BCa)
                           #   allowed: delong | bootstrap
n_images: null             # training images per class; null: all of them
size: null                 # the images' own shape
samples_to_save: 2
log_every: 0

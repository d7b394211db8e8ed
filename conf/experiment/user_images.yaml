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
  present: ???             # the signal-present images, same shape
  layout: null             # images | views | volumes; null: (N, H, W) stacks are images
  dataset: null            # array (.npz) or dataset/group (HDF5) inside both files
  test_absent: null        # signal-absent test images (split=given: absent/present train)
  test_present: null       # signal-present test images (split=given), the same shape
  split: null              # holdout | resubstitution (tests the training images) | given;
                           #   null: given with test images, else holdout
  test_fraction: 0.5       # holdout: fraction of each class held out for testing, in (0, 1)
  split_index: 0           # holdout: which of the seeded random splits (repeated splits)
  signal: null             # known Δ (.npy of one image/item): estimator=known_difference
  auc_interval: delong     # delong | bootstrap (scipy.stats.bootstrap, BCa)
n_images: null             # training images per class; null: all of them
size: null                 # the images' own shape
samples_to_save: 2
log_every: 0

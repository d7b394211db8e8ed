# The user's own images of both classes (torchstereo.images.UserImages): set them with the
# `images` keys of experiment=user_images.
_target_: torchstereo.images.UserImages  # the volume class Hydra instantiates
                                         #   allowed: a class name
absent: ${images.absent}  # the signal-absent images (images.absent of experiment=user_images)
                          #   unit: path; allowed: a file (.npy, .npz, .h5, .nii, .tif), a folder or
                          #     a glob of PNG/TIFF files
present: ${images.present}  # the signal-present images (images.present), the shape of the absent
                            # ones
                            #   unit: path; allowed: as background.absent
layout: ${images.layout}  # what a 4-D stack holds (images.layout)
                          #   allowed: null (3-D stacks: images) | images | views | volumes
dataset: ${images.dataset}  # the array or HDF5 dataset to read (null: the only one)
                            #   allowed: null or a name in the file
split: ${images.split}   # which images train the template and which test it (images.split)
                         #   allowed: null (given with test images, else holdout) | holdout |
                         #     resubstitution | given
test_absent: ${images.test_absent}  # the signal-absent test images of a given split
                                    # (images.test_absent)
                                    #   allowed: null, or a path like images.absent (with
                                    #     test_present)
test_present: ${images.test_present}  # the signal-present test images of a given split
                                      # (images.test_present)
                                      #   allowed: null, or a path like images.present (with
                                      #     test_absent)
split_index: ${images.split_index}  # which seeded holdout split (repeated splits;
                                    # images.split_index)
                                    #   allowed: integer ≥ 0
test_fraction: ${images.test_fraction}  # fraction of each class held out for testing
                                        # (images.test_fraction)
                                        #   allowed: number in (0, 1), leaving ≥ 1 test and ≥ 2
                                        #     training images
seed: ${seed}            # the holdout permutation's seed (the run's `seed`)
                         #   allowed: integer ≥ 0
scan: false              # check every image when the stage is built (false: the run does, after its
                         # size checks)
                         #   allowed: true | false

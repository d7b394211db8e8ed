# The user's own images of both classes (torchstereo.images.UserImages): set them with the
# `images` keys of experiment=user_images.
_target_: torchstereo.images.UserImages
absent: ${images.absent}
present: ${images.present}
layout: ${images.layout}
dataset: ${images.dataset}
split: ${images.split}
test_absent: ${images.test_absent}
test_present: ${images.test_present}
split_index: ${images.split_index}
test_fraction: ${images.test_fraction}
seed: ${seed}
scan: false              # the run scans the images after its size checks

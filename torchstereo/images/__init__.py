"""Observers on the user's own images: 2D images, stereo pairs or view sets, and volumes.

- :func:`observe`: two stacks in (arrays, tensors or files), the Hotelling or channelized
  Hotelling SNR with its interval (valid for non-Gaussian images), decision variables,
  empirical AUC and ROC out; explicit test sets, repeated splits (``n_splits``), iMRMC
  export and tables.
- :func:`compare`: the same observer on two or more modalities of the same cases, on one
  split, with the paired ΔAUC (DeLong) and ΔSNR intervals.
- :class:`ImageStack`: one class of images, read lazily (``.npy``, ``.npz``, HDF5, NIfTI,
  TIFF, folders of PNG/TIFF) and checked once.
- :class:`UserImages`, :class:`GivenViews`, :class:`InDataSignal`: the stages that put given
  images into an :class:`~torchstereo.observer.Observer` (``experiment=user_images``);
  :data:`PARTS` names the parts of given images (``train``, ``test``).
"""

from torchstereo.images.compare import CompareResult, compare
from torchstereo.images.observe import ObserveResult, observe, observe_locations
from torchstereo.images.stacks import LAYOUTS, ImageStack
from torchstereo.images.stages import PARTS, SPLITS, GivenViews, InDataSignal, UserImages

__all__ = [
    "LAYOUTS",
    "CompareResult",
    "PARTS",
    "SPLITS",
    "GivenViews",
    "ImageStack",
    "InDataSignal",
    "ObserveResult",
    "UserImages",
    "compare",
    "observe",
    "observe_locations",
]

"""torchstereo.channels: channelized and anthropomorphic observers.

- Laguerre–Gauss channels in 1D/2D/3D with closed-form Gaussian responses
  (:func:`laguerre_gauss_2d`, :func:`laguerre_gauss_3d`, :func:`gaussian_response`);
- :class:`Channelizer`: images ``[B, views, H, W]`` → channel outputs ``[B, n_outputs]``
  (stereo CHO: the same 2D channels on every view);
- :class:`PlatisaCHO`: the ssCHO, msCHO a/b/c and vCHO of Platiša et al. (JOSA A 2011);
- the parts of the anthropomorphic stereo observer (``experiment=anthropomorphic``): D-DOG
  channels (:func:`dense_dog_2d`), the human stereo angles, internal noise
  (:class:`InternalNoise`, :func:`internal_noise_covariance`).

Channel outputs go to the estimators of ``torchstereo.stats`` with p = number of outputs; the
analytic channelized SNR² is ``torchstereo.stats.hotelling_form`` of the channelized moments
(:meth:`Channelizer.moments`).
"""

from .anthropomorphic import (
    HUMAN_STEREO_ANGLES,
    InternalNoise,
    dense_dog_2d,
    internal_noise_covariance,
)
from .channelizer import Channelizer
from .laguerre_gauss import (
    gaussian_energy,
    gaussian_response,
    laguerre_gauss,
    laguerre_gauss_1d,
    laguerre_gauss_2d,
    laguerre_gauss_3d,
)
from .platisa import (
    DESIGNS,
    TWO_STAGE_DESIGNS,
    PlatisaCHO,
    separable_channels,
    single_slice_channels,
    slice_templates,
    template_channels,
)

__all__ = [
    "DESIGNS",
    "HUMAN_STEREO_ANGLES",
    "Channelizer",
    "InternalNoise",
    "PlatisaCHO",
    "TWO_STAGE_DESIGNS",
    "dense_dog_2d",
    "gaussian_energy",
    "gaussian_response",
    "internal_noise_covariance",
    "laguerre_gauss",
    "laguerre_gauss_1d",
    "laguerre_gauss_2d",
    "laguerre_gauss_3d",
    "separable_channels",
    "single_slice_channels",
    "slice_templates",
    "template_channels",
]

"""torchstereo.channels: channelized and anthropomorphic observers.

- Laguerre–Gauss channels in 1D/2D/3D with closed-form Gaussian responses
  (:func:`laguerre_gauss_2d`, :func:`laguerre_gauss_3d`, :func:`gaussian_response`);
- :class:`Channelizer`: images ``[B, views, H, W]`` → channel outputs ``[B, n_outputs]``
  (stereo CHO: the same 2D channels on every view);
- :class:`PlatisaCHO`: the ssCHO, msCHO a/b/c and vCHO of Platiša et al. (JOSA A 2011);
- the parts of the anthropomorphic stereo observer (``experiment=anthropomorphic``): D-DOG
  channels (:func:`dense_dog_2d`), the human stereo angles, internal noise
  (:class:`InternalNoise`, :func:`internal_noise_covariance`);
- the channel sets and observer of the FDA's LCD_CT toolbox: Gabor channels
  (:func:`gabor_2d`), sparse DoG channels (:func:`sparse_dog_2d`), the NPWE observer's eye
  filter and template (:func:`eye_filter_2d`, :func:`npwe_template`,
  :func:`linear_decision_variables`) and its rule for the LG channel width
  (:func:`channel_width_for_signal`).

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
from .dog import DENSE_DOG_LCD_CT, DOG_SAMPLINGS, SPARSE_DOG, dog_frequency_response, sparse_dog_2d
from .gabor import GABOR_DEFAULTS, gabor_2d, gabor_parameters
from .laguerre_gauss import (
    gaussian_energy,
    gaussian_response,
    laguerre_gauss,
    laguerre_gauss_1d,
    laguerre_gauss_2d,
    laguerre_gauss_3d,
)
from .npwe import (
    EYE_FILTER_DEFAULTS,
    EYE_FILTER_GRIDS,
    eye_filter,
    eye_filter_2d,
    linear_decision_variables,
    npwe_template,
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
from .width import (
    WIDTH_PER_DIAMETER,
    channel_width_for_signal,
    gaussian_diameter,
    insert_diameter,
)

__all__ = [
    "Channelizer",
    "DENSE_DOG_LCD_CT",
    "DESIGNS",
    "DOG_SAMPLINGS",
    "EYE_FILTER_DEFAULTS",
    "EYE_FILTER_GRIDS",
    "GABOR_DEFAULTS",
    "HUMAN_STEREO_ANGLES",
    "InternalNoise",
    "PlatisaCHO",
    "SPARSE_DOG",
    "TWO_STAGE_DESIGNS",
    "WIDTH_PER_DIAMETER",
    "channel_width_for_signal",
    "dense_dog_2d",
    "dog_frequency_response",
    "eye_filter",
    "eye_filter_2d",
    "gabor_2d",
    "gabor_parameters",
    "gaussian_diameter",
    "gaussian_energy",
    "gaussian_response",
    "insert_diameter",
    "internal_noise_covariance",
    "laguerre_gauss",
    "laguerre_gauss_1d",
    "laguerre_gauss_2d",
    "laguerre_gauss_3d",
    "linear_decision_variables",
    "npwe_template",
    "separable_channels",
    "single_slice_channels",
    "slice_templates",
    "sparse_dog_2d",
    "template_channels",
]

"""torchstereo.volumes: the scene g = b + s (Zafar, Yesha & Badano 2014, sections 2.1 and 2.4).

Backgrounds ``b`` (random, reproducible per volume index) and signals ``s`` (deterministic),
in data units on a ``(D, H, W)`` = ``(z, y, x)`` voxel grid centred on the origin.

- :class:`WhiteNoise`: iid Gaussian voxels (the paper's N(0, 1)).
- :class:`Lumpy`: Rolland–Barrett Gaussian lumps in a padded cube (the paper's lumpy
  background), fixed or Poisson count, analytic mean and covariance.
- :class:`ClusteredLumpy`: Bochud–Abbey–Eckstein clustered lumpy texture extended to 3D.
- :class:`Gaussian3D`, :class:`Gaussian2D`: the paper's Gaussian spot signals;
  :class:`GivenSignal`: any other lesion, given as a volume or image.
- :func:`display_to_data`, :func:`data_to_display`: the paper's 0–1 display amplitudes a′.
- :class:`FileVolumes`: stored (user) volumes as a background; :func:`save_volumes` writes
  any background's volumes to HDF5 (``python -m torchstereo.volumes``).

Every background has ``shape``, ``sample(indices, seed, *, stream=0, device=None)``,
``mean_value()``, ``covariance(voxels)`` and ``has_analytic_covariance``; the lumpy ones also
``mean(voxels)`` (their exact per-voxel ensemble mean). See :mod:`torchstereo.random`
for the per-volume random streams.
"""

from torchstereo.random import volume_generator, volume_generators
from torchstereo.volumes.base import Background
from torchstereo.volumes.clustered import ClusteredLumpy
from torchstereo.volumes.from_file import FileVolumes, save_volumes
from torchstereo.volumes.lumpy import Lumpy
from torchstereo.volumes.signals import Gaussian2D, Gaussian3D, GivenSignal
from torchstereo.volumes.units import DATA_PER_DISPLAY, data_to_display, display_to_data
from torchstereo.volumes.white_noise import WhiteNoise

__all__ = [
    "FileVolumes",
    "DATA_PER_DISPLAY",
    "Background",
    "ClusteredLumpy",
    "Gaussian2D",
    "GivenSignal",
    "Gaussian3D",
    "Lumpy",
    "WhiteNoise",
    "data_to_display",
    "display_to_data",
    "save_volumes",
    "volume_generator",
    "volume_generators",
]

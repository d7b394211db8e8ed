"""References that only the tests use: slow, obviously correct implementations beside the
fast paths of the package (a test checks one against the other).

- :func:`render_reference`, :func:`traverse_reference`: the exact renderer one pixel and one
  ray at a time (:mod:`torchstereo.testing.render`);
- :func:`lumps_reference`: every lump at every voxel, in float64
  (:mod:`torchstereo.testing.volumes`);
- :func:`kprime_reference`: K′ by a loop over offsets (:mod:`torchstereo.testing.stats`).
"""

from torchstereo.testing.render import render_reference, traverse_reference
from torchstereo.testing.stats import kprime_reference
from torchstereo.testing.volumes import lumps_reference

__all__ = ["kprime_reference", "lumps_reference", "render_reference", "traverse_reference"]

"""torchstereo.render: the visualization operator S (Eq. 8–16) of Zafar, Yesha & Badano (2014).

- :class:`Rig`: the software cameras (Ω1 pixel ratio, Ω2 cameras, Ω3 stereo angle β, Ω4 axis)
  and their rays, orthographic (Eq. 13) or perspective (Eq. 12);
- :class:`Renderer`: an ``nn.Module`` rendering ``(B, D, H, W)`` volumes to
  ``(B, views, H′, W′)`` images with MIP (Eq. 14), MinIP, line sums, absorption (Eq. 15–16),
  one slice or all slices (each method one :class:`RenderingMethod` of
  :data:`RENDERING_METHODS`, in :mod:`torchstereo.render.methods`); ``backend="plan"`` (exact
  voxel traversal or sampled, precomputed once per rig) or ``"grid_sample"``; ``matrix()`` and
  ``adjoint()`` for the linear methods; exact MIP/MinIP about y from a per-volume table, one
  tap per voxel or, with the pairwise extrema of x-neighbours, per z-slab (:class:`SlabPlan`);
- :func:`traverse`: the exact ordered ray–voxel traversal ("voxels as boxes").
"""

from torchstereo.render.methods import (
    BACKGROUND,
    LINEAR_METHODS,
    MAXIMUM,
    METHODS,
    MINIMUM,
    RENDERING_METHODS,
    Extremum,
    RenderingMethod,
    ray_weights,
    rendering_method,
    sample_opacity,
)
from torchstereo.render.plan import (
    RayPlan,
    SlabPlan,
    build_depth_plan,
    build_plan,
    build_slab_plan,
    sample_parameters,
)
from torchstereo.render.renderer import BACKENDS, MIP_TAPS, Renderer
from torchstereo.render.rig import PROJECTIONS, Rig, rotation_matrix
from torchstereo.render.traversal import ray_box, traverse

__all__ = [
    "BACKENDS",
    "BACKGROUND",
    "Extremum",
    "LINEAR_METHODS",
    "MAXIMUM",
    "METHODS",
    "MINIMUM",
    "MIP_TAPS",
    "PROJECTIONS",
    "RENDERING_METHODS",
    "RayPlan",
    "Renderer",
    "RenderingMethod",
    "Rig",
    "SlabPlan",
    "build_depth_plan",
    "build_plan",
    "build_slab_plan",
    "ray_box",
    "ray_weights",
    "rendering_method",
    "rotation_matrix",
    "sample_opacity",
    "sample_parameters",
    "traverse",
]

"""Ranges that both the pre-run checks and the stages enforce, in a module without torch.

The command line checks a configuration before torch is loaded, so that a refused value
answers at once; the stages check the same ranges when they are built. Each range lives here
once.
"""

from __future__ import annotations

__all__ = ["MAX_BETA"]

#: Largest stereo angle |β| in degrees of an observer (``render.beta``). The cameras converge
#: on the cube centre from ±β/2, so at 90° the outer views look at the volume from directions
#: a right angle apart, the limit of what fuses as one stereo pair (human stereo angles are
#: 6–10°, the paper sweeps 0–30°). Beyond it, and at 360° (β = 0 again), an angle is far more
#: likely a typo than a display. The rig itself (torchstereo.render.rig.Rig) takes any
#: |β| ≤ 180° (geometry).
MAX_BETA = 90.0

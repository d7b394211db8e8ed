"""The volumes' random streams: volume ``i`` of stream ``s`` depends only on ``(seed, s, i)``.

The generators are built by :mod:`torchstereo.random`, which owns every random stream of a
run (volumes, display noise, internal noise); the volumes are its untagged streams. This
module keeps the names the backgrounds use.
"""

from torchstereo.random import _state_template, volume_generator, volume_generators, volume_keys

__all__ = ["volume_generator", "volume_generators", "volume_keys", "_state_template"]

"""BVH (Biovision Hierarchy) files: reading (``read.py``) and writing (``write.py``). See docs/bvh.md.

- ``parse_bvh(text, ...)`` / ``read_bvh(path, ...)`` -> :class:`~pomp_jax.motion.types.Clip`;
- ``format_bvh(clip, ...)`` / ``write_bvh(path, clip, ...)`` -> BVH text / file.
"""

from pomp_jax.motion.bvh.read import (CHANNEL_NAMES, DEFAULT_JOINT_CHANNELS, DEFAULT_ROOT_CHANNELS, parse_bvh,
                                      read_bvh)
from pomp_jax.motion.bvh.write import format_bvh, write_bvh

__all__ = ["CHANNEL_NAMES", "DEFAULT_JOINT_CHANNELS", "DEFAULT_ROOT_CHANNELS", "format_bvh", "parse_bvh",
           "read_bvh", "write_bvh"]

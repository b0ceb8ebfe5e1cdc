"""Size limits on motion input, so a pathological file fails fast with a clear error instead of running for
minutes (``pomp prepare --max-joints ...``).

A BVH or DeepMimic file beyond a limit raises :class:`~pomp_jax.errors.MotionFormatError` naming the file,
the line (or field) and the limit; ``pomp prepare`` records it as a failure and goes on with the other clips.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from pomp_jax.errors import MotionFormatError

__all__ = ["InputLimits", "DEFAULT_LIMITS"]


@dataclass(frozen=True)
class InputLimits:
    """Largest motion input accepted.

    max_joints:     joints in the hierarchy (End Sites not counted).
    max_depth:      nesting depth of the hierarchy (the root is depth 0).
    max_channels:   channels (values per frame) over all joints.
    max_line_chars: characters on one line of a BVH file.
    max_frames:     frames, as declared (BVH ``Frames:``), as stored (DeepMimic rows) and after resampling.
    """

    max_joints: int = 1024
    max_depth: int = 256
    max_channels: int = 6144
    max_line_chars: int = 1_000_000
    max_frames: int = 1_000_000

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"{f.name} {v!r}: expected a positive integer")

    def check_frames(self, frames: float, src: str, *, line: int | None = None, field: str | None = None,
                     what: str = "frames") -> None:
        """Raise MotionFormatError when ``frames`` exceeds ``max_frames`` (inf counts as too many)."""
        if not frames <= self.max_frames:
            raise MotionFormatError(f"{frames:.0f} {what}; expected at most {self.max_frames} "
                                    "(raise --max-frames to accept it)", path=src, line=line, field=field)

    def check_joints(self, joints: int, src: str, *, line: int | None = None, field: str | None = None) -> None:
        """Raise MotionFormatError when ``joints`` exceeds ``max_joints``."""
        if joints > self.max_joints:
            raise MotionFormatError(f"more than {self.max_joints} joints; expected at most {self.max_joints} "
                                    "(raise --max-joints to accept it)", path=src, line=line, field=field)


DEFAULT_LIMITS = InputLimits()

"""BVH (Biovision Hierarchy) writing: ``format_bvh(clip, ...)`` / ``write_bvh(path, clip, ...)`` -> text / file.

See docs/bvh.md; reading the text back with ``parse_bvh`` gives the clip again (to the written precision).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from pomp_jax.motion import rotations as rot
from pomp_jax.motion.bvh.read import (_AXIS, _CANONICAL, CHANNEL_NAMES, DEFAULT_JOINT_CHANNELS, DEFAULT_ROOT_CHANNELS,
                                      _complete_order)
from pomp_jax.motion.types import Clip

__all__ = ["format_bvh", "write_bvh"]


def _validate_layout(chans, joint: str) -> tuple[str, ...]:
    if isinstance(chans, str):
        chans = chans.split()
    out: list[str] = []
    for c in chans:
        canon = _CANONICAL.get(str(c).lower())
        if canon is None:
            raise ValueError(f"joint {joint}: unknown channel {c!r}; expected one of {', '.join(CHANNEL_NAMES)}")
        if canon in out:
            raise ValueError(f"joint {joint}: channel {canon} listed twice")
        out.append(canon)
    return tuple(out)


def _default_layout(clip: Clip, j: int, translations: np.ndarray, offsets: np.ndarray) -> tuple[str, ...]:
    if clip.skeleton.parents[j] < 0:
        return DEFAULT_ROOT_CHANNELS
    if translations.shape[0] and np.max(np.abs(translations[:, j] - offsets[j])) > 1e-9 * max(
            1.0, float(np.max(np.abs(offsets[j])))):
        return DEFAULT_ROOT_CHANNELS
    return DEFAULT_JOINT_CHANNELS


def _resolve_layout(clip: Clip, channels, translations, offsets) -> list[tuple[str, ...]]:
    sk = clip.skeleton
    J = sk.num_joints
    if channels is None or isinstance(channels, Mapping):
        base = sk.channels if sk.channels is not None and len(sk.channels) == J else None
        layout = [tuple(base[j]) if base is not None else _default_layout(clip, j, translations, offsets)
                  for j in range(J)]
        if isinstance(channels, Mapping):
            unknown = set(channels) - set(sk.names)
            if unknown:
                raise ValueError(f"channels given for unknown joints {sorted(unknown)}")
            for name, ch in channels.items():
                layout[sk.names.index(name)] = ch
    else:
        layout = list(channels)
        if len(layout) != J:
            raise ValueError(f"channels: {len(layout)} entries for {J} joints; expected one per joint")
    return [_validate_layout(ch, sk.names[j]) for j, ch in enumerate(layout)]


def format_bvh(clip: Clip, *, channels=None, precision: int = 6) -> str:
    """BVH text for ``clip``.

    Args:
        channels: the channel layout to write. ``None`` (default): the clip's own ``skeleton.channels`` (as read),
            or where the skeleton has none, ``DEFAULT_ROOT_CHANNELS`` (XYZ position + ZYX rotation) on the root
            and on every joint whose translation differs from its offset, and ``DEFAULT_JOINT_CHANNELS`` (ZYX
            rotation) on the others. A sequence with one channel list per joint, or a mapping
            ``{joint name: channels}`` overriding some joints, selects another layout.
        precision: digits after the decimal point for every number (angles in degrees, lengths in the clip's
            units). 6 reproduces rotations to about 1e-8 rad and lengths to 5e-7 units.

    Rotations are written as Euler angles in each joint's channel order (BVH convention, see
    :mod:`pomp_jax.motion.rotations`); a joint with fewer than 3 rotation channels stores only rotations about
    those axes, and a translation axis without a position channel is written as the joint's OFFSET (anything
    else is dropped). The Frame Time is ``1/fps`` with full precision. Joints are written depth-first with
    children in index order, so a skeleton in that order (as read by ``parse_bvh``) keeps its joint indices.
    """
    sk = clip.skeleton
    J = sk.num_joints
    if J == 0:
        raise ValueError("clip has no joints; expected at least a root")
    roots = [j for j, p in enumerate(sk.parents) if p < 0]
    if len(roots) != 1 or roots[0] != 0:
        raise ValueError(f"BVH needs exactly one root joint at index 0; found roots {roots}")
    if any(not (0 <= p < j) for j, p in enumerate(sk.parents) if j):
        raise ValueError("parents must be in topological order (parents[j] < j)")
    bad = [n for n in sk.names if not n or any(ch.isspace() for ch in n) or n in ("{", "}")]
    if bad:
        raise ValueError(f"joint names {bad!r} cannot be written to BVH (empty or containing whitespace)")
    rotations = np.asarray(clip.rotations, dtype=np.float64)
    translations = np.asarray(clip.translations, dtype=np.float64)
    offsets = np.asarray(sk.offsets, dtype=np.float64).reshape(J, 3)
    for what, arr in (("rotations", rotations), ("translations", translations), ("offsets", offsets)):
        if not np.isfinite(arr).all():
            raise ValueError(f"clip {clip.name!r}: {what} contain NaN or inf; cannot write BVH")
    if not (clip.fps > 0 and math.isfinite(clip.fps)):
        raise ValueError(f"clip {clip.name!r}: fps {clip.fps}, expected a positive number")
    layout = _resolve_layout(clip, channels, translations, offsets)
    p = int(precision)
    if p < 0:
        raise ValueError(f"precision {precision}: expected >= 0")

    def num(x: float) -> str:
        s = f"{x:.{p}f}"
        return "0" if p == 0 and s in ("-0", "0") else s

    # hierarchy
    children: list[list[int]] = [[] for _ in range(J)]
    for j, par in enumerate(sk.parents):
        if par >= 0:
            children[par].append(j)
    ends: list[list[tuple[float, float, float]]] = [[] for _ in range(J)]
    for par, off in sk.end_sites:
        ends[par].append(off)
    out: list[str] = ["HIERARCHY"]
    order: list[int] = []

    # iterative depth-first emission (deep hierarchies must not hit the recursion limit)
    todo: list[tuple] = [("open", 0, 0)]
    while todo:
        item = todo.pop()
        if item[0] == "open":
            _, j, depth = item
            ind = "\t" * depth
            out.append(f"{ind}{'ROOT' if depth == 0 else 'JOINT'} {sk.names[j]}")
            out.append(f"{ind}{{")
            out.append(f"{ind}\tOFFSET {' '.join(num(v) for v in offsets[j])}")
            out.append(f"{ind}\tCHANNELS {len(layout[j])}" + "".join(" " + c for c in layout[j]))
            order.append(j)
            todo.append(("close", j, depth))
            for c in reversed(children[j]):
                todo.append(("open", c, depth + 1))
        else:
            _, j, depth = item
            ind = "\t" * depth
            for off in ends[j]:
                out.append(f"{ind}\tEnd Site")
                out.append(f"{ind}\t{{")
                out.append(f"{ind}\t\tOFFSET {' '.join(num(v) for v in off)}")
                out.append(f"{ind}\t}}")
            out.append(f"{ind}}}")

    # motion
    F = rotations.shape[0]
    cols: list[np.ndarray] = []
    euler: dict[int, tuple[str, np.ndarray]] = {}
    groups: dict[str, list[int]] = {}
    for j in range(J):
        axes = "".join(c[0] for c in layout[j] if c.endswith("rotation"))
        if axes:
            groups.setdefault(_complete_order(axes), []).append(j)
    for full, js in groups.items():
        ang = np.rad2deg(rot.quat_to_euler(rotations[:, js], full))     # (F, Jg, 3)
        for g, j in enumerate(js):
            euler[j] = (full, ang[:, g])
    for j in order:
        for c in layout[j]:
            if c.endswith("position"):
                cols.append(translations[:, j, _AXIS[c[0]]])
            else:
                full, ang = euler[j]
                cols.append(ang[:, full.index(c[0])])
    out.append("MOTION")
    out.append(f"Frames: {F}")
    out.append(f"Frame Time: {1.0 / clip.fps!r}")
    if cols:
        data = np.stack(cols, axis=1)
        data = np.where(np.abs(data) < 0.5 * 10.0 ** -p, 0.0, data)   # no "-0.000000"
        fmt = " ".join([f"%.{p}f"] * data.shape[1])
        out.extend(fmt % tuple(row) for row in data.tolist())
    return "\n".join(out) + "\n"


def write_bvh(path, clip: Clip, *, channels=None, precision: int = 6) -> Path:
    """Write ``clip`` to ``path`` as BVH (see :func:`format_bvh`); returns the path."""
    text = format_bvh(clip, channels=channels, precision=precision)
    p = Path(path)
    p.write_text(text, encoding="utf-8", newline="\n")
    return p

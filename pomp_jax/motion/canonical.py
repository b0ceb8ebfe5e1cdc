"""Canonical motion: metres, Y up, forward +Z, ground at y = 0; resampling; left/right mirroring.

Everything here is host-side numpy (float64) on :class:`~pomp_jax.motion.types.Clip`; see ``docs/motion.md``.

- :func:`detect_scale` finds the length unit from the character's head-to-foot bone chain (pose independent),
  snapped to a known unit (m, cm, mm, inch, foot, CMU/PFNN's 0.056444 m).
- :func:`canonicalize` scales to metres, rotates Z-up sources to Y-up, optionally turns the source's forward
  axis onto +Z, and shifts the ground so the lowest foot joint over the contact frames is at y = 0.
- :func:`root_joint` is the joint that carries the root motion (Bandai's ``joint_Root`` is a static dummy;
  the motion is on ``Hips``).
- :func:`body_joints` is that joint and its descendants (the joints that move with the character).
- :func:`resample` changes the frame rate (slerp for rotations, linear for translations).
- :func:`mirror_pairs` / :func:`mirror` reflect a clip across the YZ plane and swap left/right joints.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from . import rotations as rot
from .skeleton import ancestors, fk_clip_full
from .types import Clip, Skeleton

__all__ = [
    "KNOWN_UNITS", "FOOT_PATTERN", "bone_lengths", "moving_joints", "character_chain_length", "detect_scale",
    "scale_to_metres", "root_joint", "body_joints", "foot_joint_indices", "canonicalize", "resample", "mirror_pairs",
    "mirror", "ground_height",
]

#: length units a mocap file may use, in metres (name -> factor). "cmu" is the CMU/PFNN unit
#: (1 unit = 5.6444 cm; PFNN multiplies CMU positions by 5.6444 to get cm).
KNOWN_UNITS: dict[str, float] = {
    "m": 1.0, "foot": 0.3048, "dm": 0.1, "cmu": 0.056444, "inch": 0.0254, "cm": 0.01, "mm": 0.001,
}
#: head-joint-to-foot-joint bone chain of an adult, metres (measured: Bandai 1.46, CMU 31 1.46-1.50,
#: Daz 43 1.57 to the ankle, DeepMimic 1.38 neck-to-ankle). Used only to pick the unit.
NOMINAL_CHAIN_M = 1.45
FOOT_PATTERN = re.compile(r"foot|ankle|toe", re.IGNORECASE)
_HEAD_PATTERN = re.compile(r"head", re.IGNORECASE)
_NECK_PATTERN = re.compile(r"neck", re.IGNORECASE)
_HIPS_PATTERN = re.compile(r"(hips?|pelvis)", re.IGNORECASE)
_END_PATTERN = re.compile(r"end|site|nub|top", re.IGNORECASE)


# ------------------------------------------------------------------------------------------- units
def moving_joints(clip: Clip, *, rel_tol: float = 1e-6) -> list[int]:
    """Joints whose local translation changes over the clip (the root motion carriers)."""
    t = np.asarray(clip.translations, dtype=np.float64)
    if t.shape[0] < 2:
        return []
    ref = max(1e-12, float(np.abs(t).max()))
    spread = np.abs(t - t[:1]).max(axis=(0, 2))
    return [int(j) for j in np.nonzero(spread > rel_tol * ref)[0]]


def bone_lengths(clip: Clip) -> np.ndarray:
    """(J,) length of each joint's bone to its parent: |median local translation|; 0 for roots and for
    joints whose translation moves (root motion, e.g. Bandai's Hips under the static joint_Root)."""
    t = np.asarray(clip.translations, dtype=np.float64)
    lengths = np.linalg.norm(np.median(t, axis=0), axis=-1) if t.shape[0] else np.zeros(clip.skeleton.num_joints)
    lengths[moving_joints(clip)] = 0.0
    lengths[[j for j, p in enumerate(clip.skeleton.parents) if p < 0]] = 0.0
    return lengths


def _path_to_root(parents: Sequence[int], lengths: np.ndarray, j: int) -> float:
    """Sum of the bone lengths from joint j up to its root (the root's own length excluded)."""
    s = 0.0
    for a in [j] + ancestors(parents, j):
        if parents[a] >= 0:
            s += float(lengths[a])
    return s


def _tree_diameter(parents: Sequence[int], lengths: np.ndarray) -> float:
    """Longest leaf-to-leaf path through the tree (weighted by bone length)."""
    n = len(parents)
    down = np.zeros(n)  # longest path from j down into its subtree
    best = 0.0
    for j in range(n - 1, -1, -1):
        kids = [k for k in range(n) if parents[k] == j]
        arms = sorted((down[k] + lengths[k] for k in kids), reverse=True)
        if arms:
            down[j] = arms[0]
            best = max(best, arms[0] + (arms[1] if len(arms) > 1 else 0.0))
    return best


def character_chain_length(clip: Clip) -> tuple[float, str]:
    """Head-to-foot bone chain length in clip units, and how it was found.

    head: the deepest joint named like ``head`` (else ``neck``); foot: the farthest joint named like
    foot/ankle/toe. The chain is the sum of bone lengths from each up to the common root. Without such
    names, the tree diameter / 1.2 (a human's longest path is hand to foot, about 1.2 x this chain).
    """
    sk = clip.skeleton
    lengths = bone_lengths(clip)
    names = [n for n in sk.names]
    ups = [j for j, n in enumerate(names) if _HEAD_PATTERN.search(n) and not _END_PATTERN.search(n)]
    if not ups:
        ups = [j for j, n in enumerate(names) if _NECK_PATTERN.search(n)]
    feet = [j for j, n in enumerate(names) if FOOT_PATTERN.search(n)]
    if ups and feet:
        up = max(_path_to_root(sk.parents, lengths, j) for j in ups)
        down = max(_path_to_root(sk.parents, lengths, j) for j in feet)
        return up + down, "head-to-foot chain"
    return _tree_diameter(sk.parents, lengths) / 1.2, "tree diameter / 1.2"


def detect_scale(clip: Clip, *, nominal_chain_m: float = NOMINAL_CHAIN_M, snap: bool = True) -> float:
    """Factor converting the clip's lengths to metres, from the character's head-to-foot chain.

    The raw estimate ``nominal_chain_m / chain`` is snapped to the nearest of :data:`KNOWN_UNITS` when it is
    within a factor 1.4 of it (so an adult of any height gets the exact unit); otherwise the raw estimate is
    returned. Measured on the project's data: Bandai -> 0.01 (cm), CMU 31 -> 0.056444, CMU Daz 43 -> 0.01
    (cm, not inches), DeepMimic -> 1.0.
    """
    chain, _ = character_chain_length(clip)
    if not (chain > 0 and math.isfinite(chain)):
        raise ValueError(f"clip {clip.name!r}: cannot measure the character (bone chain {chain}); pass scale=")
    raw = nominal_chain_m / chain
    if snap:
        name, unit = min(KNOWN_UNITS.items(), key=lambda kv: abs(math.log(raw / kv[1])))
        if abs(math.log(raw / unit)) <= math.log(1.4):
            return unit
    return raw


def _scale_skeleton(sk: Skeleton, s: float) -> Skeleton:
    return sk.replace(offsets=np.asarray(sk.offsets, dtype=np.float64) * s,
                      end_sites=tuple((p, tuple(float(v) * s for v in o)) for p, o in sk.end_sites))


def scale_to_metres(clip: Clip, scale: float) -> Clip:
    """Multiply every length (translations, offsets, End Sites) by ``scale``; rotations unchanged."""
    s = float(scale)
    if not (s > 0 and math.isfinite(s)):
        raise ValueError(f"scale {scale!r}: expected a positive finite number")
    return clip.replace(skeleton=_scale_skeleton(clip.skeleton, s),
                        translations=np.asarray(clip.translations, dtype=np.float64) * s)


# ----------------------------------------------------------------------------------- root and feet
def root_joint(skeleton: Skeleton, translations: np.ndarray | None = None) -> int:
    """Index of the joint that carries the root motion.

    With ``translations`` (F, J, 3): the first joint (topological order) whose translation moves over the
    frames. Otherwise by name: the first joint named exactly hips/hip/pelvis (Bandai/CMU ``Hips``, Daz
    ``hip``), else the first joint whose parent is -1 (DeepMimic ``root``). Features use this joint's
    ground projection and heading as the character's root frame.
    """
    if translations is not None:
        t = np.asarray(translations, dtype=np.float64)
        if t.ndim == 3 and t.shape[0] > 1:
            ref = max(1e-12, float(np.abs(t).max()))
            spread = np.abs(t - t[:1]).max(axis=(0, 2))
            moving = np.nonzero(spread > 1e-6 * ref)[0]
            if moving.size:
                return int(moving[0])
    for j, n in enumerate(skeleton.names):
        if _HIPS_PATTERN.fullmatch(n.split(":")[-1]):
            return j
    return next(j for j, p in enumerate(skeleton.parents) if p < 0)


def body_joints(skeleton: Skeleton, root: int | None = None) -> list[int]:
    """The joints of the body: the root-motion joint ``root`` (default :func:`root_joint`) and its
    descendants, in index order. Joints above it are scene nodes that do not move with the character (Bandai's
    static ``joint_Root`` at the world origin); on skeletons whose root joint carries the motion (CMU,
    DeepMimic) this is every joint."""
    r = root_joint(skeleton) if root is None else int(root)
    parents = list(skeleton.parents)
    if not 0 <= r < len(parents):
        raise IndexError(f"root joint {r} outside the skeleton's {len(parents)} joints")
    inside = [False] * len(parents)
    for j, p in enumerate(parents):  # parents precede children (topological order)
        inside[j] = j == r or (p >= 0 and inside[p])
    return [j for j, keep in enumerate(inside) if keep]


def foot_joint_indices(skeleton: Skeleton, feet: Sequence[str | int] | None = None) -> list[int]:
    """Foot joints: given names/indices, else every joint named like foot/ankle/toe (case-insensitive)."""
    if feet:
        return [f if isinstance(f, (int, np.integer)) else skeleton.index(f) for f in feet]
    return [j for j, n in enumerate(skeleton.names) if FOOT_PATTERN.search(n)]


def ground_height(clip: Clip, global_positions: np.ndarray, global_rotations: np.ndarray | None = None, *,
                  feet: Sequence[str | int] | None = None, up: int = 1, contact_speed: float | None = None
                  ) -> float:
    """Height of the ground under the clip: the lowest foot point over the contact frames.

    Foot points: the foot joints plus the End Sites hanging off them (toe tips), when global_rotations are
    given. A frame is a contact frame for a foot point when that point moves slower than
    ``contact_speed`` (default: 1 character-chain-length per second, ~1.5 m/s) in the horizontal plane; if no
    point is ever in contact (a clip entirely in the air) the lowest foot point of the whole clip is used.
    Without foot joints, the lowest joint.
    """
    sk = clip.skeleton
    gp = np.asarray(global_positions, dtype=np.float64)
    idx = foot_joint_indices(sk, feet)
    if not idx:
        idx = list(range(sk.num_joints))
    pts = [gp[:, idx]]
    if global_rotations is not None and sk.end_sites:
        tips = [(p, o) for p, o in sk.end_sites if p in idx]
        if tips:
            gr = np.asarray(global_rotations, dtype=np.float64)
            par = np.array([p for p, _ in tips])
            off = np.array([o for _, o in tips], dtype=np.float64)
            pts.append(gp[:, par] + rot.quat_rotate(gr[:, par], off))
    pts = np.concatenate(pts, axis=1)  # (F, P, 3)
    heights = pts[..., up]
    if contact_speed is None:
        chain, _ = character_chain_length(clip)
        contact_speed = chain
    if pts.shape[0] >= 2:
        horiz = np.delete(pts, up, axis=-1)
        v = np.linalg.norm(np.diff(horiz, axis=0), axis=-1) * clip.fps
        v = np.concatenate([v[:1], v], axis=0)
        slow = v < contact_speed
        if slow.any():
            return float(heights[slow].min())
    return float(heights.min())


# -------------------------------------------------------------------------------------- canonicalize
_AXES = {"x": 0, "y": 1, "z": 2}


def _axis_vector(spec: str) -> np.ndarray:
    s = spec.strip().lower()
    sign = -1.0 if s.startswith("-") else 1.0
    a = s.lstrip("+-")
    if a not in _AXES:
        raise ValueError(f"axis {spec!r}: expected one of +x, -x, +y, -y, +z, -z")
    v = np.zeros(3)
    v[_AXES[a]] = sign
    return v


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit quaternion rotating unit vector a onto unit vector b (180 degrees about a perpendicular axis)."""
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:
        perp = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        return np.array([0.0, *perp])
    q = np.array([1.0 + c, *np.cross(a, b)])
    return q / np.linalg.norm(q)


def _apply_world_rotation(clip: Clip, q: np.ndarray) -> Clip:
    """Rotate the whole clip in the world by unit quaternion q (applied to every root joint)."""
    roots = [j for j, p in enumerate(clip.skeleton.parents) if p < 0]
    r = np.array(clip.rotations, dtype=np.float64)
    t = np.array(clip.translations, dtype=np.float64)
    r[:, roots] = rot.quat_mul(q, r[:, roots])
    t[:, roots] = rot.quat_rotate(q, t[:, roots])
    return clip.replace(rotations=r, translations=t)


def canonicalize(clip: Clip, *, up_axis: str = "y", forward: str = "+z", scale: float | None = None,
                 feet: Sequence[str | int] | None = None, ground: bool = True) -> Clip:
    """Canonical clip: metres, Y up, the source's ``forward`` axis turned onto +Z, ground at y = 0.

    up_axis: the source's up axis ("y", "z", "-z", ...); a Z-up source is rotated so +Z becomes +Y.
    forward: the (source, after the up fix) horizontal axis the character faces at zero heading; rotated
             about Y onto +Z ("+z" = keep; DeepMimic characters face "+x").
    scale:   source unit in metres (None: :func:`detect_scale`).
    feet:    foot joint names/indices for the ground (default: names matching foot/ankle/toe).
    ground:  shift Y so the lowest foot point over the contact frames (:func:`ground_height`) is at 0.
    X/Z positions are kept (no re-centring). Rotations stay unit quaternions.
    """
    s = detect_scale(clip) if scale is None else float(scale)
    out = scale_to_metres(clip, s)
    up = _axis_vector(up_axis if up_axis.strip()[0] in "+-" else "+" + up_axis)
    world = _rotation_between(up, np.array([0.0, 1.0, 0.0]))
    fwd = rot.quat_rotate(world, _axis_vector(forward))
    if abs(fwd[1]) > 1e-9:
        raise ValueError(f"forward {forward!r} is not horizontal for up axis {up_axis!r}")
    world = rot.quat_mul(_rotation_between(fwd, np.array([0.0, 0.0, 1.0])), world)
    if not np.allclose(world, [1.0, 0.0, 0.0, 0.0]):
        out = _apply_world_rotation(out, world)
    if ground and out.num_frames:
        grot, gpos = fk_clip_full(out)
        h = ground_height(out, gpos, grot, feet=feet)
        roots = [j for j, p in enumerate(out.skeleton.parents) if p < 0]
        t = np.array(out.translations, dtype=np.float64)
        t[:, roots, 1] -= h
        out = out.replace(translations=t)
    labels = dict(out.labels)
    labels.setdefault("source_scale_m", s)
    return out.replace(labels=labels)


# ------------------------------------------------------------------------------------------ resample
def resample(clip: Clip, fps: float) -> Clip:
    """Resample to ``fps`` frames per second: slerp for rotations, linear for translations.

    Output frame k is at time k / fps; there are floor(duration * fps) + 1 frames with
    duration = (F - 1) / clip.fps, so the last source frame is reached only when the ratio divides it.
    """
    fps = float(fps)
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps {fps!r}: expected a positive finite number")
    f = clip.num_frames
    if f == 0:
        return clip.replace(fps=fps)
    duration = (f - 1) / clip.fps
    n = int(math.floor(duration * fps + 1e-9)) + 1
    src = np.arange(n, dtype=np.float64) * (clip.fps / fps)
    i0 = np.clip(np.floor(src + 1e-9).astype(np.int64), 0, f - 1)
    i1 = np.minimum(i0 + 1, f - 1)
    a = np.clip(src - i0, 0.0, 1.0)
    q = rot.quat_continuity(np.asarray(clip.rotations, dtype=np.float64), axis=0)
    t = np.asarray(clip.translations, dtype=np.float64)
    rq = rot.quat_slerp(q[i0], q[i1], np.broadcast_to(a[:, None], (n, clip.skeleton.num_joints)))
    rt = t[i0] + a[:, None, None] * (t[i1] - t[i0])
    return clip.replace(rotations=rq, translations=rt, fps=fps)


# ------------------------------------------------------------------------------------------- mirror
def _swap_word(m: re.Match) -> str:
    w = m.group(0)
    table = {"left": "right", "right": "left", "Left": "Right", "Right": "Left", "LEFT": "RIGHT", "RIGHT": "LEFT"}
    return table[w]


def _mirror_candidates(name: str) -> list[str]:
    """Names the mirror twin of ``name`` could have, most specific pattern first."""
    out = []
    # Left/Right, left_/right_, LEFT/RIGHT anywhere (CMU LeftHip, DeepMimic left_hip, Daz leftEye)
    if re.search(r"left|right|LEFT|RIGHT|Left|Right", name):
        out.append(re.sub(r"LEFT|RIGHT|Left|Right|left|right", _swap_word, name))
    # suffixes _L/_R, .L/.R, -L/-R, _l/_r (Bandai UpperArm_L)
    m = re.search(r"([_.\- ])([LRlr])$", name)
    if m:
        other = {"L": "R", "R": "L", "l": "r", "r": "l"}[m.group(2)]
        out.append(name[: m.start(2)] + other)
    # prefixes L/R or l/r followed by an upper-case letter, digit or separator (CMU LHipJoint, Daz lThigh)
    m = re.match(r"^([LRlr])(?=[A-Z0-9_.\-])", name)
    if m:
        other = {"L": "R", "R": "L", "l": "r", "r": "l"}[m.group(1)]
        out.append(other + name[1:])
    # last resort: any leading l/r/L/R (CMU lhand/rhand); accepted only if the twin name exists
    if name[:1] in "LRlr":
        out.append({"L": "R", "R": "L", "l": "r", "r": "l"}[name[0]] + name[1:])
    return out


def mirror_pairs(names: Sequence[str], pairs: Sequence[tuple[str | int, str | int]] | None = None) -> list[int]:
    """Left/right permutation: ``perm[j]`` is the index of j's mirror twin (j itself for centre joints).

    pairs: explicit (left, right) name or index pairs; otherwise detected from the name patterns ``_L``/``_R``
    suffixes (Bandai), ``Left``/``Right`` (CMU), ``l``/``r`` prefixes before a capital (Daz ``lThigh``, CMU
    ``LHipJoint``) and ``left_``/``right_`` (DeepMimic). Raises ValueError if the result is not an involution.
    """
    names = list(names)
    index = {n: i for i, n in enumerate(names)}
    perm = list(range(len(names)))
    if pairs is not None:
        for a, b in pairs:
            ia = a if isinstance(a, (int, np.integer)) else index.get(a)
            ib = b if isinstance(b, (int, np.integer)) else index.get(b)
            if ia is None or ib is None:
                raise ValueError(f"mirror pair ({a!r}, {b!r}): joint not in ({', '.join(names)})")
            perm[ia], perm[ib] = int(ib), int(ia)
    else:
        for i, n in enumerate(names):
            for c in _mirror_candidates(n):
                if c != n and c in index:
                    perm[i] = index[c]
                    break
    for i, k in enumerate(perm):
        if perm[k] != i:
            raise ValueError(f"mirror pairs are not symmetric: {names[i]!r} -> {names[k]!r} -> "
                             f"{names[perm[k]]!r}; pass pairs= explicitly")
    return perm


def _reflect_quat(q: np.ndarray, axis: int) -> np.ndarray:
    """Conjugate rotation M R M for the reflection M across the plane normal to ``axis``."""
    out = np.array(q, dtype=np.float64)
    for a in range(3):
        if a != axis:
            out[..., 1 + a] *= -1.0
    return out


def mirror(clip: Clip, axis: str = "x", pairs: Sequence[tuple[str | int, str | int]] | None = None) -> Clip:
    """Reflect a clip across the plane normal to ``axis`` (default x -> -x, the YZ plane) and swap left/right.

    Every joint's local translation and rest offset is reflected, every local rotation R becomes M R M
    (for x: (w, x, y, z) -> (w, x, -y, -z)), and joint data (and End Sites) move to the mirror twin, so
    ``FK(mirror(clip))[:, j] == M FK(clip)[:, perm[j]]``. Mirroring twice gives the clip back.
    Raises ValueError when the permutation is not a symmetry of the hierarchy.
    """
    ax = _AXES.get(axis.strip().lower().lstrip("+-"))
    if ax is None:
        raise ValueError(f"axis {axis!r}: expected x, y or z")
    sk = clip.skeleton
    perm = np.asarray(mirror_pairs(sk.names, pairs))
    for j, p in enumerate(sk.parents):
        pp = sk.parents[perm[j]]
        if (p < 0) != (pp < 0) or (p >= 0 and perm[p] != pp):
            raise ValueError(f"mirror: {sk.names[j]!r} and its twin {sk.names[perm[j]]!r} have parents that are "
                             "not twins; the skeleton is not left/right symmetric under these pairs")
    m = np.ones(3)
    m[ax] = -1.0
    r = _reflect_quat(np.asarray(clip.rotations)[:, perm], ax)
    t = np.asarray(clip.translations, dtype=np.float64)[:, perm] * m
    off = np.asarray(sk.offsets, dtype=np.float64)[perm] * m
    end_sites = tuple((int(perm[p]), tuple(float(v) * float(mv) for v, mv in zip(o, m))) for p, o in sk.end_sites)
    new_sk = sk.replace(offsets=off, end_sites=end_sites)
    return clip.replace(skeleton=new_sk, rotations=r, translations=t)

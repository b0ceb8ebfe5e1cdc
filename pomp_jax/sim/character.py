"""MJCF character built from any skeleton: ~15 capsule/box/sphere colliders sized from bone lengths.

Frames. The skeleton is canonical (metres, Y up, forward +Z). Each skeleton joint at or below the simulated
root becomes one MuJoCo body whose frame IS that joint's frame, placed at the joint's rest offset in its
parent's frame, with body quaternion = the joint's local rotation in the reference pose. A ball joint's qpos
is therefore the rotation relative to the reference pose: ``q_local = q_ref * qpos_ball``. "fixed" joints are
welded at their reference rotation. The root body gets a free joint in MuJoCo's Z-up world; the canonical
world is mapped into MuJoCo's by the fixed rotation ``C2M`` (canonical x, y, z -> MuJoCo y, z, x), so the
character's forward +Z becomes MuJoCo +X and up Y becomes MuJoCo +Z (gravity stays -Z).

Mass. Each collider's mass is its volume times ``density``; the default 1050 kg/m^3 is a whole-body average
after Dempster (1955) / Winter, *Biomechanics and Motor Control of Human Movement* (4th ed., 2009, Table 4.1:
segment densities 1.0-1.1 g/cm^3). Collisions: character geoms have contype=1, conaffinity=0 and terrain
contype=conaffinity=1, so only character-terrain pairs collide unless ``collide_self``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.motion.rotations import quat_mul
from pomp_jax.motion.skeleton import forward_kinematics
from pomp_jax.motion.types import Skeleton
from pomp_jax.sim.colliders import CharacterSpec, ColliderSpec, character_spec

REF_HEIGHT = 1.70           # metres; JSON sizes are for this stature
HEAD_JOINT_FRACTION = 0.82  # (head joint - lowest joint) / stature; mocap head joints sit near the skull base
C2M = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # v_mujoco = C2M @ v_canonical
Q_C2M = np.array([0.5, 0.5, 0.5, 0.5])                                # the same rotation, (w, x, y, z)


@dataclass(frozen=True)
class CharacterConfig:
    """Builder options. Angles in radians, density kg/m^3, friction MuJoCo's (slide, spin, roll)."""

    density: float = 1050.0
    limit_margin: float = math.radians(15.0)   # added to the range of motion seen in data
    default_limit: float = math.radians(170.0)  # ball-joint cone when there is no range-of-motion data
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    armature: float = 0.02                     # kg m^2 per dof; keeps explicit PD stable at ms timesteps
    collide_self: bool = False
    family: str | None = None                  # None: detect from joint names


@dataclass(frozen=True)
class Character:
    """A built character. ``body_xml`` is the MJCF <body> tree (goes inside <worldbody>)."""

    skeleton: Skeleton
    spec: CharacterSpec
    body_xml: str
    root: int                                  # skeleton index of the simulated root
    kinds: tuple[str, ...]                     # per skeleton joint: "root", "ball", "fixed" or "above" (not simulated)
    ref_rotations: np.ndarray                  # (J, 4) local reference (standing) rotations
    ref_root_pos: np.ndarray                   # (3,) canonical root position that stands on y = 0
    height: float                              # estimated stature, metres
    colliders: tuple[str, ...]                 # collider (geom) names, impulse order
    collider_bodies: tuple[int, ...]           # skeleton joint each collider rides on
    limits: dict[str, float] = field(default_factory=dict)  # ball joint -> cone half-angle (rad)
    config: CharacterConfig = CharacterConfig()

    @property
    def num_joints(self) -> int:
        return self.skeleton.num_joints


def character_mass(model) -> float:
    """Total body mass (kg) of a compiled ``mujoco.MjModel``."""
    return float(np.sum(model.body_mass))


def foot_colliders(character: Character) -> list[str]:
    """Names of the character's foot colliders (spec shape "foot": the foot boxes and, split at the toe joint,
    the toe boxes), in collider order."""
    return [n for n, c in zip(character.colliders, character.spec.colliders) if c.shape == "foot"]



def fk(skeleton: Skeleton, rotations: np.ndarray, root_pos: np.ndarray | None = None):
    """FK of one pose (``motion.skeleton.forward_kinematics``): local rotations (J, 4), the skeleton's offsets
    as translations (root at ``root_pos`` if given) -> world positions (J, 3), world rotations (J, 4), numpy."""
    offs = np.array(skeleton.offsets, dtype=np.float64, copy=True)
    if root_pos is not None:
        roots = [j for j, p in enumerate(skeleton.parents) if p < 0]
        offs[roots] = root_pos
    wq, pos = forward_kinematics(skeleton, np.asarray(rotations, np.float64), offs)
    return np.asarray(pos, np.float64), np.asarray(wq, np.float64)


def rom_from_rotations(character_or_skeleton, rotations: np.ndarray, ref_rotations: np.ndarray | None = None,
                       quantile: float = 0.995) -> dict[str, float]:
    """Range of motion per joint from data: the ``quantile`` of the angle (rad) between each frame's local
    rotation and the reference rotation. rotations: (F, J, 4)."""
    skel = getattr(character_or_skeleton, "skeleton", character_or_skeleton)
    if ref_rotations is None:
        ref_rotations = getattr(character_or_skeleton, "ref_rotations", None)
    rotations = np.asarray(rotations, dtype=np.float64)
    check_shape("rotations", rotations, (None, skel.num_joints, 4))
    ref = np.tile([1.0, 0, 0, 0], (skel.num_joints, 1)) if ref_rotations is None else np.asarray(ref_rotations)
    r = Rotation.from_quat(ref[None, :, [1, 2, 3, 0]].repeat(len(rotations), 0).reshape(-1, 4)).inv() * \
        Rotation.from_quat(rotations[..., [1, 2, 3, 0]].reshape(-1, 4))
    ang = r.magnitude().reshape(len(rotations), skel.num_joints)
    return {n: float(np.quantile(ang[:, j], quantile)) for j, n in enumerate(skel.names)}


def _centroid(names, index, pos):
    return np.mean([pos[index(n)] for n in names], axis=0)


def _unit(v, fallback):
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.asarray(fallback, dtype=np.float64)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _quat_str(rot_matrix) -> str:
    q = Rotation.from_matrix(rot_matrix).as_quat()[[3, 0, 1, 2]]
    return _fmt(q)


def _geom(c: ColliderSpec, s: float, idx, pos, up, lateral, ground: float | None = None):
    """World (canonical) geometry of one collider at joint positions ``pos``: dict(type, size, pos, R or
    fromto). ``ground``: height of the sole, feet only (``build_character`` passes the foot turned flat)."""
    p0, p1 = _centroid(c.frm, idx, pos), _centroid(c.to, idx, pos)
    if c.shape == "capsule":
        r = c.radius * s
        if np.linalg.norm(p1 - p0) < 1e-6:
            return dict(type="sphere", size=[r], pos=p0, R=np.eye(3))
        return dict(type="capsule", size=[r], fromto=(p0, p1))
    if c.shape == "sphere":
        r = c.radius * s
        d = _unit(p1 - p0, up)
        return dict(type="sphere", size=[r], pos=p1 + r * d, R=np.eye(3))
    if c.shape == "box":
        a = p1 - p0
        ya = _unit(a, up)
        xa = _unit(lateral - (lateral @ ya) * ya, np.cross(ya, [0, 0, 1.0]))
        za = np.cross(xa, ya)
        half = [c.half[0] * s, np.linalg.norm(a) / 2 + c.pad * s, c.half[1] * s]
        return dict(type="box", size=half, pos=(p0 + p1) / 2, R=np.stack([xa, ya, za], 1))
    if ground is None:
        raise ValueError(f"foot collider {c.name!r} needs a ground height")
    # foot: horizontal box from heel to toe, bottom at ``ground``; "rear" ends at the
    # toe joint, "front" (a collider on the toe body) runs from the toe joint to the toe tip
    f = p1 - p0
    f = _unit(f - (f @ up) * up, np.cross(lateral, up))
    xa = _unit(np.cross(up, f), lateral)
    back = p1 if c.segment == "front" else p0 - c.heel * s * f
    front = p1 if c.segment == "rear" else p1 + c.toe * s * f
    length = (front - back) @ f
    top = (p1 if c.segment == "front" else p0) @ up
    half = [c.half[0] * s, max(top - ground, 0.02 * s) / 2, length / 2]
    centre = (back + front) / 2
    centre = centre - (centre @ up) * up + ((top + ground) / 2) * up
    return dict(type="box", size=half, pos=centre, R=np.stack([xa, up, f], 1))


def foot_stance_rotations(feet, index, pos: np.ndarray, up: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per foot collider: (R (3, 3), pivot (3,)) turning that foot, about its ankle (the centroid of ``from``),
    from its reference-pose pitch to the stance pitch: the heel-to-toe-joint drop angle of the planted foot
    (the foot whose toe joint is lowest in the reference pose). A reference pose taken from a walk has one
    foot in the air, often toe-down; its box, made horizontal and down to the ground in that pose, came out
    tilted and ~10 cm too tall (measured on Bandai's reference, a 64 vs 39 degree drop), so the character
    stood on one platform shoe. Both feet of a skeleton are taken to share one anatomy."""
    if not feet:
        return {}

    def ends(c):
        return np.mean([pos[index(n)] for n in c.frm], 0), np.mean([pos[index(n)] for n in c.to], 0)

    def drop(d):
        return math.atan2(-(d @ up), float(np.linalg.norm(d - (d @ up) * up)))

    planted = min(feet, key=lambda c: ends(c)[1] @ up)
    p0, p1 = ends(planted)
    want = drop(p1 - p0)
    out = {}
    for c in feet:
        a, b = ends(c)
        d = b - a
        horiz = d - (d @ up) * up
        if np.linalg.norm(horiz) < 1e-9 or np.linalg.norm(d) < 1e-9:
            out[c.name] = (np.eye(3), a)
            continue
        axis = _unit(np.cross(up, horiz), [1.0, 0.0, 0.0])        # lateral axis of this foot
        # rotating d about axis by +t lowers its tip for t > 0 (right-handed, axis = up x forward)
        t = want - drop(d)
        out[c.name] = (Rotation.from_rotvec(axis * t).as_matrix(), a)
    return out


def build_character(skeleton: Skeleton, rom: dict[str, float] | None = None,
                    ref_rotations: np.ndarray | None = None, config: CharacterConfig = CharacterConfig()) -> Character:
    """Character for ``skeleton`` (canonical metres). ``ref_rotations`` (J, 4): a standing pose (e.g. the first
    frame of a walk) that fixes which way is up for boxes and feet; identity (the rest pose) when None.
    ``rom``: joint name -> observed max angle (rad) from the reference, e.g. from ``rom_from_rotations``."""
    J = skeleton.num_joints
    check_shape("skeleton.offsets", np.asarray(skeleton.offsets), (J, 3))
    ref = np.tile([1.0, 0, 0, 0], (J, 1)) if ref_rotations is None else np.asarray(ref_rotations, np.float64)
    check_shape("ref_rotations", ref, (J, 4))
    ref = ref / np.linalg.norm(ref, axis=-1, keepdims=True)
    spec = character_spec(skeleton, config.family)
    root = skeleton.index(spec.root)
    pos, wq = fk(skeleton, ref)
    wR = Rotation.from_quat(wq[:, [1, 2, 3, 0]]).as_matrix()
    up = np.array([0.0, 1.0, 0.0])

    # simulated subtree and joint kinds
    kinds = []
    for j, name in enumerate(skeleton.names):
        a, inside = j, False
        while a >= 0:
            if a == root:
                inside = True
                break
            a = skeleton.parents[a]
        kinds.append("root" if j == root else ("above" if not inside else spec.kinds.get(name, "ball")))
        if kinds[-1] not in ("root", "ball", "fixed", "above"):
            raise PompInputError(f"joint {name!r}: kind {kinds[-1]!r}, expected ball or fixed", field="joints")
    sub = [j for j in range(J) if kinds[j] != "above"]
    ysub = pos[sub, 1]
    height = float((ysub.max() - ysub.min()) / HEAD_JOINT_FRACTION)
    s = height / REF_HEIGHT
    if not (0.3 < height < 3.0):
        raise PompInputError(f"standing height {height:.3f} m is implausible; is the skeleton in metres "
                             "and ref_rotations a standing pose?", field="skeleton")
    if spec.lateral:
        lateral = _unit(pos[skeleton.index(spec.lateral[0])] - pos[skeleton.index(spec.lateral[1])], [1.0, 0, 0])
    else:
        lateral = np.array([1.0, 0.0, 0.0])
    feet = [c for c in spec.colliders if c.shape == "foot"]
    stance = foot_stance_rotations(feet, skeleton.index, pos, up)

    geoms: dict[int, list[str]] = {j: [] for j in sub}
    cnames, cbodies = [], []
    lowest = np.inf
    for c in spec.colliders:
        b = skeleton.index(c.body)
        if kinds[b] == "above":
            raise PompInputError(f"collider {c.name!r} rides on {c.body!r}, above the root", field="colliders")
        if c.shape == "foot":      # built on the foot turned flat (stance), then turned back with it
            rc, pivot = stance[c.name]
            sp = pos.copy()
            for n in (*c.frm, *c.to):
                k = skeleton.index(n)
                sp[k] = pivot + rc @ (pos[k] - pivot)
            own_ground = min(sp[skeleton.index(n), 1] for n in c.to) - 0.025 * s
            g = _geom(c, s, skeleton.index, sp, up, lateral, own_ground)
            g = dict(g, pos=pivot + rc.T @ (g["pos"] - pivot), R=rc.T @ g["R"])
        else:
            g = _geom(c, s, skeleton.index, pos, up, lateral)
        Rb, ob = wR[b], pos[b]
        attrs = f'name={quoteattr("c_" + c.name)} type="{g["type"]}" size="{_fmt(g["size"])}"'
        if "fromto" in g:
            q0, q1 = (Rb.T @ (p - ob) for p in g["fromto"])
            attrs += f' fromto="{_fmt(np.concatenate([q0, q1]))}"'
            lowest = min(lowest, min(p[1] for p in g["fromto"]) - g["size"][0])
        else:
            attrs += f' pos="{_fmt(Rb.T @ (g["pos"] - ob))}" quat="{_quat_str(Rb.T @ g["R"])}"'
            ext = np.abs(g["R"]) @ np.asarray(g["size"] * (3 if g["type"] == "sphere" else 1))[:3]
            lowest = min(lowest, g["pos"][1] - ext[1])
        geoms[b].append(f"<geom {attrs}/>")
        cnames.append(c.name)
        cbodies.append(b)

    limits = {}
    for j in sub:
        if kinds[j] == "ball":
            name = skeleton.names[j]
            lim = config.default_limit if rom is None or name not in rom else rom[name] + config.limit_margin
            limits[name] = float(min(lim, math.pi))

    offs = np.asarray(skeleton.offsets, dtype=np.float64)
    ref_root_pos = pos[root] - np.array([0.0, lowest - 0.001, 0.0])

    def body(j: int, depth: int) -> str:
        ind = "  " * depth
        name = skeleton.names[j]
        if j == root:
            head = (f'{ind}<body name={quoteattr(name)} pos="{_fmt(C2M @ ref_root_pos)}" '
                    f'quat="{_fmt(quat_mul(Q_C2M, wq[j]))}">\n{ind}  <freejoint name="root"/>\n')
        else:
            head = f'{ind}<body name={quoteattr(name)} pos="{_fmt(offs[j])}" quat="{_fmt(ref[j])}">\n'
            if kinds[j] == "ball":
                lim = limits[name]
                lt = "true" if lim < math.pi - 1e-6 else "false"
                head += (f'{ind}  <joint name={quoteattr("j_" + name)} type="ball" limited="{lt}" '
                         f'range="0 {lim:.6g}" armature="{config.armature:g}"/>\n')
        inner = "".join(f"{ind}  {g}\n" for g in geoms[j])
        if kinds[j] in ("ball", "root") and not geoms[j]:
            inner += f'{ind}  <inertial pos="0 0 0" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>\n'
        kids = "".join(body(k, depth + 1) for k in skeleton.children(j))
        return head + inner + kids + f"{ind}</body>\n"

    return Character(skeleton=skeleton, spec=spec, body_xml=body(root, 2), root=root, kinds=tuple(kinds),
                     ref_rotations=ref, ref_root_pos=ref_root_pos, height=height, colliders=tuple(cnames),
                     collider_bodies=tuple(cbodies), limits=limits, config=config)


def character_defaults_xml(config: CharacterConfig = CharacterConfig()) -> str:
    """<default> block for character geoms (density, friction, collision bits)."""
    aff = 1 if config.collide_self else 0
    return (f'<default><geom contype="1" conaffinity="{aff}" condim="3" friction="{_fmt(config.friction)}" '
            f'density="{config.density:g}"/></default>')

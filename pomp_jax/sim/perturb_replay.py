"""``pomp simulate DATASET --perturb CONFIG``: perturbed replays (bumps, pulls), falls and get-ups as extra clips.

The paper extends its data with ~90k frames of falling, getting up and rebalancing (sections 3.1, 4.1) so that
the kinematic module learns to respond to contact impulses. Here, per episode (C MuJoCo, the replay's model,
PD and retargeted targets, ``replayer.ClipReplayer.targets``):

1. a base clip of the chosen contents is tracked with the replay's residual root bound;
2. at a random time a **bump** hits a random body part: an impulse ``J`` N s (log-uniform in
   ``bump.impulse_ns``) spread over ``bump.duration_s`` as a constant force, horizontal direction uniform,
   a vertical component from ``bump.vertical``; with probability ``pull.probability`` an **end-effector pull**
   (a bounded spring, ``perturb.Pull``'s law) drags a hand toward a point ``pull.distance_m`` away;
3. from the bump on, the residual root bound drops to ``free_root_bound`` (0: fully physical) so the
   character can lose balance; it keeps tracking the clip's mocap. If its pelvis stays above
   ``fall_height`` x its standing height for ``recover_s`` after the bump ended, it **recovered**: the residual
   comes back and the episode ends with the clip;
4. otherwise it **falls** (pelvis below the threshold): the target freezes at the pose it lies in (lying) for
   ``lie_s``; then, face up or face down (the body's front against the vertical), the matching get-up clip of the
   dataset (content containing ``getup`` and ``faceup`` / ``facedown``, e.g. DeepMimic's on the training
   skeleton) is rotated and moved to where the character lies, blended in from the lying pose over ``blend_s``
   and tracked with the residual bound ``getup_root_bound``; its last frame is held ``tail_s``. The get-up
   **succeeded** when, at the end, the pelvis is back above 0.8 x the standing height and the head above it.

Per frame a state label: the base clip's own content, ``bumping`` (from the bump until recovery or fall),
``lying``, ``getting-up``. Every episode is stored as an extra clip of the dataset (``perturb_<seed>_<k>_<base>``,
same split as its base clip) holding the prepare arrays of the SIMULATED motion (it is the motion the kinematic
module should learn to produce), the sim slots (the same motion, its impulses, ``sim_failed``) and per-frame
``state`` (int8, -1 = the clip's content, else an index into ``STATES``) and ``content`` (index into the
dataset's content vocabulary, which gains the three state names). Episode k draws from
``numpy.random.default_rng([seed, k])``, so any episode is reproducible alone; resume skips episodes whose
record has the run's config hash.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from pomp_jax.errors import PompInputError, read_json_object
from pomp_jax.motion.features import left_right_pairs
from pomp_jax.sim.character import C2M
from pomp_jax.sim.mpc_runner import MPCRunner
from pomp_jax.sim.perturb import Pushes
from pomp_jax.sim.replayer import ClipReplayer, SimulateConfig, Targets
from pomp_jax.sim.wrench import Wrench, external_wrench_summary

STATES = ("bumping", "lying", "getting-up")
VERSION = 1


@dataclass(frozen=True)
class BumpDistribution:
    """Random bumps. ``bodies``: (collider name, weight) pairs; names not on the character are ignored."""

    impulse_ns: tuple[float, float] = (20.0, 400.0)      # log-uniform magnitude, N s
    duration_s: tuple[float, float] = (0.1, 0.2)         # the impulse is a constant force over this time
    vertical: tuple[float, float] = (-0.2, 0.3)          # vertical component of the direction before normalising
    time: tuple[float, float] = (0.2, 0.5)               # bump start as a fraction of the base clip
    bodies: tuple[tuple[str, float], ...] = (("pelvis", 2.0), ("abdomen", 2.0), ("chest", 3.0), ("head", 1.0),
                                             ("upper_arm_l", 1.0), ("upper_arm_r", 1.0), ("thigh_l", 0.5),
                                             ("thigh_r", 0.5))


@dataclass(frozen=True)
class PullDistribution:
    """End-effector pulls: a spring of ``stiffness`` N/m bounded by ``max_force`` N toward a point."""

    probability: float = 0.25
    effectors: tuple[str, ...] = ("hand_l", "hand_r")   # collider names
    distance_m: tuple[float, float] = (0.2, 0.6)
    duration_s: tuple[float, float] = (0.5, 1.5)
    stiffness: float = 400.0
    max_force: float = 150.0


@dataclass(frozen=True)
class PerturbConfig:
    """One perturbation run (JSON: the same field names; nested ``bump`` / ``pull`` objects)."""

    seed: int = 0
    episodes: int = 100
    contents: tuple[str, ...] = ("walk", "run")     # base clips: content prefixes (empty: every clip)
    split: str | None = "train"
    bump: BumpDistribution = field(default_factory=BumpDistribution)
    pull: PullDistribution = field(default_factory=PullDistribution)
    free_root_bound: float = 0.3       # residual root bound (body weights) from the bump on
    recover_s: float = 1.0             # standing this long after the bump: recovered
    fall_height: float = 0.55          # pelvis below this fraction of its standing height: lying
    lie_s: float = 0.7                 # lying this long before the get-up starts
    getup: bool = True
    getup_root_bound: float = 1.0      # residual root bound while getting up (body weights)
    blend_s: float = 0.5
    tail_s: float = 1.0
    max_seconds: float = 15.0          # an episode never runs longer


def _fail(field_name: str, msg: str, path) -> PompInputError:
    return PompInputError(msg, path=path, field=field_name)


def _pair(v, name: str, path, positive: bool = False) -> tuple[float, float]:
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise _fail(name, f"{v!r}; expected [low, high] finite numbers", path)
    lo, hi = float(v[0]), float(v[1])
    if lo > hi or (positive and lo < 0):
        raise _fail(name, f"{v!r}; expected low <= high{' and low >= 0' if positive else ''}", path)
    return lo, hi


def _sub(cls, d, prefix: str, path):
    if not isinstance(d, dict):
        raise _fail(prefix, f"{type(d).__name__}; expected an object", path)
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise _fail(f"{prefix}.{unknown[0]}" if prefix else unknown[0],
                    f"unknown field; expected one of {sorted(known)}", path)
    out = {}
    base = cls()
    for k, v in d.items():
        name = f"{prefix}.{k}" if prefix else k
        default = getattr(base, k)
        if k in ("bump", "pull"):
            out[k] = _sub(BumpDistribution if k == "bump" else PullDistribution, v, name, path)
        elif k == "bodies":
            if not isinstance(v, list) or not all(isinstance(b, (list, tuple)) and len(b) == 2
                                                  and isinstance(b[0], str) and isinstance(b[1], (int, float))
                                                  and b[1] >= 0 for b in v) or not v:
                raise _fail(name, f"{v!r}; expected a non-empty list of [collider name, weight >= 0]", path)
            out[k] = tuple((str(b[0]), float(b[1])) for b in v)
        elif k in ("contents", "effectors"):
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise _fail(name, f"{v!r}; expected a list of strings", path)
            out[k] = tuple(v)
        elif isinstance(default, tuple):
            out[k] = _pair(v, name, path, positive=k != "vertical")
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise _fail(name, f"{v!r}; expected true or false", path)
            out[k] = v
        elif k == "split":
            if v not in (None, "train", "val", "test"):
                raise _fail(name, f"{v!r}; expected null, train, val or test", path)
            out[k] = v
        elif isinstance(default, int):
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise _fail(name, f"{v!r}; expected an integer >= 0", path)
            out[k] = v
        else:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise _fail(name, f"{v!r}; expected a finite number >= 0", path)
            out[k] = float(v)
    return cls(**out)


def load_perturb_config(path: str | Path) -> PerturbConfig:
    """Read a JSON perturbation config; every error names the file and the field."""
    path = Path(path)
    d = read_json_object(path, "perturbation config")
    cfg = _sub(PerturbConfig, d, "", path)
    if not 0.0 <= cfg.pull.probability <= 1.0:
        raise _fail("pull.probability", f"{cfg.pull.probability}; expected 0..1", path)
    if not 0.0 < cfg.fall_height < 1.0:
        raise _fail("fall_height", f"{cfg.fall_height}; expected between 0 and 1", path)
    return cfg


def perturb_hash(cfg: PerturbConfig, sim_cfg: SimulateConfig, fps: float) -> str:
    rec = {"version": VERSION, "fps": fps, "perturb": asdict(cfg), "sim": asdict(sim_cfg)}
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------------------------------
# One episode


class Bump(NamedTuple):
    collider: str
    body: int              # MuJoCo body id
    start: int             # frame
    frames: int
    impulse_ns: float
    direction: np.ndarray  # (3,) canonical unit vector


class PullDraw(NamedTuple):
    collider: str
    body: int
    start: int
    frames: int
    offset: np.ndarray     # (3,) canonical metres from the effector's position at the pull start


class Episode(NamedTuple):
    qpos: np.ndarray            # (F, nq) simulated, in the targets' shifted frame
    impulses: np.ndarray        # (F, C, 3) world canonical N s
    state: np.ndarray           # (F,) int8: -1 own content, else index into STATES
    failed: np.ndarray          # (F,) bool: non-finite state, reset
    outcome: str                # "recovered" | "fell" (no get-up clip) | "got-up" | "stayed-down" | "unperturbed"
    face: str | None            # "up" | "down" for falls
    record: dict
    wrench: Wrench              # (F - 1, K) fields: the external wrench on the root in every physics step


def draw_bump(rng: np.random.Generator, cfg: BumpDistribution, model, frames: int, fps: float,
              impulse_ns: float | None = None) -> Bump:
    """A random bump for a clip of ``frames`` frames (``impulse_ns`` fixes the magnitude)."""
    names = [(n, w) for n, w in cfg.bodies if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) >= 0]
    if not names:
        raise PompInputError(f"none of the bump bodies {[n for n, _ in cfg.bodies]} is a collider of the character",
                             field="bump.bodies")
    w = np.array([x for _, x in names], np.float64)
    k = int(rng.choice(len(names), p=w / w.sum()))
    lo, hi = cfg.impulse_ns
    mag = float(np.exp(rng.uniform(np.log(max(lo, 1e-6)), np.log(max(hi, 1e-6))))) if lo > 0 else float(rng.uniform(lo, hi))
    ang = rng.uniform(0.0, 2 * np.pi)
    d = np.array([np.sin(ang), rng.uniform(*cfg.vertical), np.cos(ang)])
    d /= np.linalg.norm(d)
    nb = max(1, int(round(rng.uniform(*cfg.duration_s) * fps)))
    start = int(rng.uniform(*cfg.time) * frames)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + names[k][0])
    return Bump(names[k][0], int(model.geom_bodyid[gid]), start, nb, mag if impulse_ns is None else float(impulse_ns), d)


def draw_pull(rng: np.random.Generator, cfg: PullDistribution, model, frames: int, fps: float) -> PullDraw | None:
    effs = [n for n in cfg.effectors if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) >= 0]
    if not effs or rng.uniform() >= cfg.probability:
        return None
    n = effs[int(rng.integers(len(effs)))]
    ang = rng.uniform(0.0, 2 * np.pi)
    off = np.array([np.sin(ang), rng.uniform(0.0, 0.5), np.cos(ang)])
    off *= rng.uniform(*cfg.distance_m) / np.linalg.norm(off)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n)
    return PullDraw(n, int(model.geom_bodyid[gid]), int(rng.uniform(0.1, 0.6) * frames),
                    max(1, int(round(rng.uniform(*cfg.duration_s) * fps))), off)


def _lateral_bodies(model, ch, sk) -> list[int]:
    """(left, right) MuJoCo bodies of the character's lateral pair (family file, else the first mirror pair)."""
    if ch.spec.lateral:
        names = list(ch.spec.lateral)
    else:
        pairs = left_right_pairs(sk.names)
        if not pairs:
            raise PompInputError("the skeleton has no left/right joint pair to tell front from back",
                                 field="skeleton.names")
        names = [sk.names[pairs[0][0]], sk.names[pairs[0][1]]]
    return [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names]


def _head_body(model) -> int:
    """The highest body of the reference pose (qpos0): the head."""
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    return int(1 + np.argmax(d.xpos[1:, 2]))


def _front_up(model, d, ch, sk) -> float:
    """Dot of the body's front (cross(left - right hip, pelvis -> head)) with the vertical: > 0 face up."""
    left, right = _lateral_bodies(model, ch, sk)
    across = d.xpos[left] - d.xpos[right]
    up = d.xpos[_head_body(model)] - d.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, sk.names[ch.root])]
    front = np.cross(across, up)                   # MuJoCo frame: a right-handed (left, up) pair gives front
    n = np.linalg.norm(front)
    return float(front[2] / n) if n > 1e-9 else 0.0


def _yaw_of(model, qpos: np.ndarray, ch, sk) -> float:
    """Heading (MuJoCo frame, about +z) of the body's front projected on the ground."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    left, right = _lateral_bodies(model, ch, sk)
    across = d.xpos[left] - d.xpos[right]
    front = np.cross(across, [0.0, 0.0, 1.0])
    return float(np.arctan2(front[1], front[0]))


def align_clip(model, target_qpos: np.ndarray, to_xy: np.ndarray, dyaw: float) -> np.ndarray:
    """Rotate qpos (F, nq) of a free-root character about the vertical through frame 0's root by ``dyaw`` and
    move that root to ``to_xy`` (MuJoCo x, y)."""
    q = np.array(target_qpos, np.float64, copy=True)
    c, s = np.cos(dyaw), np.sin(dyaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    o = q[0, :3].copy()
    q[:, :3] = (q[:, :3] - o) @ Rz.T + np.array([to_xy[0], to_xy[1], o[2]])
    qz = np.array([np.cos(dyaw / 2), 0.0, 0.0, np.sin(dyaw / 2)])
    for i in range(len(q)):
        r = np.empty(4)
        mujoco.mju_mulQuat(r, qz, q[i, 3:7])
        q[i, 3:7] = r
    return q


def blend_qpos(model, a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    """Interpolate two qpos (free root + ball joints) with weight w in [0, 1] (slerp on every quaternion)."""
    v = np.zeros(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0, a, b)
    out = np.array(a, np.float64, copy=True)
    mujoco.mj_integratePos(model, out, v, float(w))
    return out


def run_episode(rep: ClipReplayer, t: Targets, cfg: PerturbConfig, rng: np.random.Generator,
                getups: dict[str, np.ndarray], impulse_ns: float | None = None) -> Episode:
    """Simulate one perturbed episode of the base clip prepared in ``t`` (module doc). ``getups``: face
    ("up" / "down") -> get-up target qpos (G, nq) on the same model (``ClipReplayer.targets`` of the get-up
    clip, placed on the same ground)."""
    model, ch, sk = t.model, t.ch, rep.sk
    fps = rep.fps
    F = t.target_qpos.shape[0]
    bump = draw_bump(rng, cfg.bump, model, F, fps, impulse_ns)
    pull = draw_pull(rng, cfg.pull, model, F, fps)
    use_mpc = rep.cfg.controller == "mpc"
    if use_mpc:      # no assist in any phase (the root gets exactly 0); the bodies scored about their root, so a
        # bumped character is not failed for being off its reference (realtime_mpc.CLOSED_LOOP_RELATIVE)
        runner = MPCRunner(t.runner, np.asarray(t.runner.controller.kp, np.float64), rep.cfg.mpc, "buffer",
                           rep.cfg.fail_distance, relative=True)
        scale_track = scale_free = scale_getup = 0.0
    else:            # one runner; the phases' residual root bounds are root_scale multiples of its bound
        base = rep.cfg.root_bound if rep.cfg.root_bound > 0 else 1.0
        runner = t.runner if base == rep.cfg.root_bound else rep.make_runner(ch, model, base)
        scale_track, scale_free, scale_getup = (rep.cfg.root_bound / base, cfg.free_root_bound / base,
                                                cfg.getup_root_bound / base)
    frame_dt = 1.0 / fps
    ref_vel = np.zeros((F, model.nv))
    for i in range(1, F):
        mujoco.mj_differentiatePos(model, ref_vel[i], frame_dt, t.target_qpos[i - 1], t.target_qpos[i])
    ref_vel[0] = ref_vel[1] if F > 1 else 0.0
    st = runner.reset_qpos(t.target_qpos[:1], ref_vel[:1], prev_targets=t.target_qpos[:1])
    d = st.sims[0].data
    stand_h = float(np.median(t.target_qpos[:, 2]))
    low_h = cfg.fall_height * stand_h
    head = _head_body(model)
    root_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, sk.names[ch.root])
    max_frames = int(cfg.max_seconds * fps)
    force = bump.direction * (bump.impulse_ns / (bump.frames * frame_dt))              # canonical, N
    qs, imps, states, fails = [d.qpos.copy()], [np.zeros((len(t.geoms), 3))], [-1], [False]
    steps: list[Wrench] = []                            # per stepped frame, (1, K) fields
    phase, since, face, outcome = "track", 0, None, "recovered"
    frozen = None
    getup_q = None
    pull_target = None
    nb = max(1, int(cfg.blend_s * fps))

    def target(phase: str, i: int, since: int):
        """(target qpos (nq,), velocity mode, root scale, state label) of frame i, ``since`` frames into
        ``phase`` (the clip's frames while tracking, the frozen pose while lying, the blend into the get-up clip
        and the clip, its last frame held, while getting up)."""
        if phase in ("track", "bumped", "recovered"):    # toward the clip's velocity (zero once it has ended)
            return (t.target_qpos[min(i, F - 1)], "all", scale_free if phase == "bumped" else scale_track,
                    0 if phase == "bumped" else -1)
        if phase == "lying":
            return frozen, "none", scale_free, 1
        if since < nb:
            return blend_qpos(model, blend_from, getup_q[0], (since + 1) / nb), "none", scale_getup, 2
        return getup_q[min(since - nb, len(getup_q) - 1)], "none", scale_getup, 2

    i = 0
    while True:
        i += 1
        if i >= max_frames:
            outcome = {"bumped": "recovered", "lying": "stayed-down", "getup": "stayed-down"}.get(phase, outcome)
            break
        # --- state machine (decided on the state at the start of the frame)
        h = float(d.xpos[root_body, 2])
        if phase == "track" and i >= bump.start and bump.impulse_ns > 0:
            phase, since = "bumped", 0
        elif phase == "bumped":
            if h < low_h:
                phase, since = "lying", 0
            elif since >= bump.frames + int(cfg.recover_s * fps):
                phase = "recovered"
        elif phase == "lying" and since >= int(cfg.lie_s * fps):
            face = "up" if _front_up(model, d, ch, sk) > 0 else "down"
            if not cfg.getup or face not in getups:
                outcome = "fell"
                break
            g = getups[face]
            dyaw = _yaw_of(model, d.qpos, ch, sk) - _yaw_of(model, g[0], ch, sk)
            getup_q = align_clip(model, g, d.qpos[:2], dyaw)
            blend_from = d.qpos.copy()
            phase, since = "getup", 0
        if phase in ("recovered", "track") and i >= F:
            outcome = "recovered" if phase == "recovered" else "unperturbed"
            break
        # --- target and PD of this frame
        if phase == "lying" and frozen is None:
            frozen = d.qpos.copy()
        if phase == "getup" and since - nb >= len(getup_q) - 1 + int(cfg.tail_s * fps):
            ok = float(d.xpos[root_body, 2]) > 0.8 * stand_h and d.xpos[head, 2] > d.xpos[root_body, 2]
            outcome = "got-up" if ok else "stayed-down"
            break
        tq, tv, scale, label = target(phase, i, since)
        if use_mpc:                                      # the horizon: this phase's next targets
            runner.future = np.stack([target(phase, i + h, since + h)[0] for h in range(rep.cfg.mpc.horizon)])
        # --- external forces (pushes of this frame): their impulse is recorded on the collider they act on, as a
        # contact with the object that bumps / pulls the character would be
        bodies, forces = [], []
        if bump.start <= i < bump.start + bump.frames:
            bodies.append(bump.body)
            forces.append(force)
        if pull is not None and pull.start <= i < pull.start + pull.frames:
            if pull_target is None:
                pull_target = d.xpos[pull.body] + pull.offset @ C2M.T
            f = cfg.pull.stiffness * (pull_target - d.xpos[pull.body])                     # MuJoCo world, N
            f = f * min(1.0, cfg.pull.max_force / max(float(np.linalg.norm(f)), 1e-9))
            bodies.append(pull.body)
            forces.append(f @ C2M)
        pushes = None
        if bodies:
            n, fr = len(bodies), st.sims[0].frame
            pushes = Pushes(np.array([bodies]), np.full((1, n), fr), np.full((1, n), fr + 1), np.array([forces]),
                            np.zeros((1, n, 3)))
        good = d.qpos.copy()
        st, imp, bad = runner.step_qpos(st, tq[None], pushes, root_scale=[scale], track_velocity=tv)
        if bad[0]:                                       # reset to the last good state at rest
            d.qpos[:], d.qvel[:] = good, 0.0
            mujoco.mj_forward(model, d)
            imp[:] = 0.0
        since += 1
        steps.append(st.wrench)
        qs.append(d.qpos.copy())
        imps.append(imp[0])
        states.append(label)
        fails.append(bool(bad[0]))
    K = rep.cfg.substeps
    wrench = Wrench(*(np.concatenate([getattr(w, f) for w in steps]) if steps else np.zeros((0, K), dt)
                      for f, dt in (("force", float), ("torque", float), ("pushed", bool))))
    rec = {"bump": {"collider": bump.collider, "frame": bump.start, "frames": bump.frames,
                    "impulse_ns": round(bump.impulse_ns, 3), "direction": [round(float(x), 4) for x in bump.direction]},
           "pull": None if pull is None else {"collider": pull.collider, "frame": pull.start, "frames": pull.frames,
                                              "offset_m": [round(float(x), 4) for x in pull.offset]},
           "outcome": outcome, "face": face, "controller": rep.cfg.controller,
           "external_wrench": external_wrench_summary(*wrench),
           "root_bound": 0.0 if use_mpc else {"track": rep.cfg.root_bound, "bumped": cfg.free_root_bound,
                                               "getup": cfg.getup_root_bound}}
    imps[0] = imps[1] if len(imps) > 1 else imps[0]
    return Episode(np.array(qs), np.array(imps), np.array(states, np.int8), np.array(fails), outcome, face, rec,
                   wrench)


__all__ = ["STATES", "PerturbConfig", "BumpDistribution", "PullDistribution", "load_perturb_config", "perturb_hash",
           "Bump", "PullDraw", "Episode", "draw_bump", "draw_pull", "align_clip", "blend_qpos", "run_episode"]

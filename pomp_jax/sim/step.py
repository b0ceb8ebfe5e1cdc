"""One animation frame of simulation: PD toward a target pose, several MJX substeps, contact impulses.

``sim_step(sim, state, target) -> (state, pose, impulses)`` is pure, jittable and vmappable over characters
(``jax.vmap(sim_step, in_axes=(None, 0, 0))``). Its outputs (and the target it reads) pass through
``jax.lax.stop_gradient``: the simulator is a non-differentiable plug-in; gradients of surrounding code
(e.g. the network producing the target) are unaffected. Impulses are per collider, (C, 3) N s per frame,
in canonical WORLD axes (contacts with the terrain, plus pushes and pulls on the collider of the body they act
on); ``impulses_in_root_frame(impulses, root_yaw)`` turns them into the character's root
frame (heading only, the ``features.motion_features`` definition). The conversion is left to the caller on
purpose: the root frame's heading is defined by the facing of the whole pose (hips and shoulders), which the
data pipeline (``clip_features``) and the closed loop (``loop.facing_yaw``) compute; one conversion function
keeps the stored impulses and the loop's impulses in the same frame.

Optional target conditioning (``lift_targets``, ``track_velocity``, ``interpolate_targets``, ``root_scale``;
off by default) mirrors C MuJoCo's ``cmujoco.CSim``: the closed loop (``loop.LoopConfig``) turns it on, as
``realtime.HostLoop`` does.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field, replace
from typing import NamedTuple

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from pomp_jax.errors import PompInputError  # noqa: E402
from pomp_jax.sim.character import C2M, Character  # noqa: E402
from pomp_jax.sim.clearance import TRACK_VELOCITY, lift_qpos, substep_qpos, target_velocity  # noqa: E402
from pomp_jax.sim.contacts import geom_contact_forces, impulses_in_root_frame  # noqa: E402,F401
from pomp_jax.sim.pd import PDConfig, model_gains, pd_torques, with_root_damping  # noqa: E402
from pomp_jax.sim.perturb import Pull, Pushes, xfrc  # noqa: E402
from pomp_jax.sim.pose import Pose, PoseMap, make_pose_map, pose_to_qpos, qpos_to_pose  # noqa: E402
from pomp_jax.sim.scene import SceneConfig, build_model  # noqa: E402
from pomp_jax.sim.terrain import Terrain  # noqa: E402


@dataclass(frozen=True)
class SimConfig:
    """fps of the animation; ``substeps`` physics steps per frame (timestep = 1 / (fps * substeps)).
    ``pull_gain_scales``: while a ``Pull`` acts on a body, the PD torque (kp error and set-point velocity
    terms; the joint damping stays) of the first joint up the chain from that body is scaled by the first
    value, the next joint's by the second, ... (paper Sec. 4.2, target tracking: the pulled end effector's
    PD influence is removed and reduced proportionally on the related limbs; ``pull_dof_scales``).
    ``ground_offset`` (m): how far the simulator's floor lies below the dataset's ground, the shift ``pomp
    simulate`` applied to the training data (``pose.PoseMap.height_offset``; ``replay.stage_ground_offset``
    reads it from a dataset's simulate stage)."""

    fps: float = 30.0
    substeps: int = 8
    pd: PDConfig = PDConfig()
    iterations: int = 10
    ls_iterations: int = 10
    max_contact_points: int = -1
    pull_gain_scales: tuple[float, ...] = (0.0, 0.25, 0.5)
    ground_offset: float = 0.0


@dataclass(frozen=True, eq=False)
class SimMeta:
    """Static part of a Sim (hashed by identity)."""

    pose_map: PoseMap
    config: SimConfig
    collider_geoms: tuple[int, ...]
    mj_model: mujoco.MjModel = field(repr=False)
    character: Character = field(repr=False)

    @functools.cached_property
    def pull_dof_scales(self) -> np.ndarray:
        """(nbody, nv) float32: row b = the PD torque scale of every dof while body b is pulled
        (``SimConfig.pull_gain_scales`` over the jointed bodies from b up to the root; 1 elsewhere; the free
        root's dofs are never scaled)."""
        return pull_dof_scales(self.mj_model, self.config.pull_gain_scales)

    @property
    def frame_dt(self) -> float:
        return 1.0 / self.config.fps


@jax.tree_util.register_pytree_node_class
class Sim:
    """MJX model + PD gains kp, kd per dof (pytree leaves) + static metadata."""

    def __init__(self, model: mjx.Model, kp: jax.Array, kd: jax.Array, meta: SimMeta):
        self.model, self.kp, self.kd, self.meta = model, kp, kd, meta

    def tree_flatten(self):
        return (self.model, self.kp, self.kd), self.meta

    @classmethod
    def tree_unflatten(cls, meta, leaves):
        return cls(leaves[0], leaves[1], leaves[2], meta)

    def body_id(self, joint_name: str) -> int:
        return int(mujoco.mj_name2id(self.meta.mj_model, mujoco.mjtObj.mjOBJ_BODY, joint_name))


class SimState(NamedTuple):
    """data: MJX state; frame: () int32 animation frames stepped since ``sim_init``; prev_target: (nq,) the
    qpos of the last target stepped toward (after any lift; meaningful when frame > 0), which target-velocity
    tracking differentiates against (None in states built by hand: no tracking possible)."""

    data: mjx.Data
    frame: jax.Array
    prev_target: jax.Array | None = None


def make_sim(character: Character, terrain: Terrain | None = None, config: SimConfig = SimConfig()) -> Sim:
    """Compile the scene (C model + MJX model) for ``character`` on ``terrain`` (None: flat plane)."""
    scene = SceneConfig(timestep=1.0 / (config.fps * config.substeps), iterations=config.iterations,
                        ls_iterations=config.ls_iterations, max_contact_points=config.max_contact_points)
    mj = build_model(character, terrain, scene)
    config = replace(config, pd=with_root_damping(config.pd, mj))
    pm = replace(make_pose_map(character, mj), height_offset=float(config.ground_offset))
    kp, kd = model_gains(mj, pm, character.spec.groups, character.skeleton.names, config.pd)
    if config.pd.damping_in_model:
        mj.dof_damping[:] = kd
    geoms = tuple(int(mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n)) for n in character.colliders)
    meta = SimMeta(pm, config, geoms, mj, character)
    return Sim(mjx.put_model(mj), jnp.asarray(kp, jnp.float32), jnp.asarray(kd, jnp.float32), meta)


def sim_init(sim: Sim, pose: Pose, qvel: jax.Array | None = None) -> SimState:
    """State at ``pose`` (canonical) with velocities ``qvel`` (nv,) or zero. Jitted, so its arrays are
    committed like ``sim_step``'s outputs (an uncommitted input would make a jitted step compile twice)."""
    if qvel is None:
        qvel = jnp.zeros(sim.meta.pose_map.nv, jnp.float32)
    return _sim_init(sim, pose, jnp.asarray(qvel, jnp.float32))


@jax.jit
def _sim_init(sim: Sim, pose: Pose, qvel: jax.Array) -> SimState:
    d = mjx.make_data(sim.model)
    qpos = pose_to_qpos(sim.meta.pose_map, pose)
    d = d.replace(qpos=qpos, qvel=qvel)
    d = mjx.kinematics(sim.model, d)
    return SimState(d, jnp.zeros((), jnp.int32), qpos)


def pull_dof_scales(model: mujoco.MjModel, scales: tuple[float, ...]) -> np.ndarray:
    """(nbody, nv) float32 PD torque scales per pulled body (``SimConfig.pull_gain_scales``): walking from the
    body to its ancestors, the k-th body that has a ball / hinge joint gets ``scales[k]`` on its dofs. The walk
    stays on the limb: it stops at the first body with more than one child (chest, pelvis) and at the root."""
    out = np.ones((model.nbody, model.nv), np.float32)
    free = {int(model.jnt_bodyid[j]) for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}
    children = np.bincount(np.asarray(model.body_parentid)[1:], minlength=model.nbody)
    for b in range(1, model.nbody):
        k, a = 0, b
        while a > 0 and k < len(scales) and (a == b or children[a] <= 1):
            n = int(model.body_dofnum[a])
            if n > 0 and a not in free:
                adr = int(model.body_dofadr[a])
                out[b, adr:adr + n] = scales[k]
                k += 1
            a = int(model.body_parentid[a])
    return out


def pull_dof_scale(meta: SimMeta, pull: Pull | None) -> jax.Array | None:
    """(nv,) product of the active pulls' rows of ``meta.pull_dof_scales`` (None without a pull)."""
    if pull is None or pull.body.shape[0] == 0 or not meta.config.pull_gain_scales:
        return None
    rows = jnp.asarray(meta.pull_dof_scales)[pull.body]                                   # (K, nv)
    return jnp.prod(jnp.where(jnp.asarray(pull.active)[:, None], rows, 1.0), axis=0)


def pull_dof_scale_np(meta: SimMeta, pull: Pull | None) -> np.ndarray | None:
    """``pull_dof_scale`` in numpy for ONE character (C MuJoCo, ``cmujoco.CSim``)."""
    if pull is None or np.shape(pull.body)[0] == 0 or not meta.config.pull_gain_scales:
        return None
    rows = meta.pull_dof_scales[np.asarray(pull.body)]
    return np.prod(np.where(np.asarray(pull.active)[:, None], rows, 1.0), axis=0)


def push_onto_colliders(meta: SimMeta) -> np.ndarray:
    """(C, nbody) 0/1 matrix: an external force on a body counts on the first collider of that body (the
    object that pushes or pulls touches it there); bodies without a collider are dropped."""
    geoms = np.asarray(meta.collider_geoms)
    body_of = np.asarray(meta.mj_model.geom_bodyid)[geoms]                       # (C,)
    first = np.array([int(np.flatnonzero(body_of == b)[0]) if np.any(body_of == b) else -1
                      for b in range(meta.mj_model.nbody)])
    onto = np.zeros((len(geoms), meta.mj_model.nbody), np.float32)
    onto[first[first >= 0], np.flatnonzero(first >= 0)] = 1.0
    return onto


def sim_step(sim: Sim, state: SimState, target: Pose, pushes: Pushes | None = None,
             pull: Pull | None = None, *, terrain: Terrain | None = None, lift_targets: bool = False,
             track_velocity: str = "none", interpolate_targets: bool = False,
             root_scale: jax.Array | None = None) -> tuple[SimState, Pose, jax.Array]:
    """Advance one animation frame. Returns (state, simulated pose, impulses (C, 3) N s in canonical
    world axes; see ``impulses_in_root_frame``).

    Target conditioning (static switches, off by default; ``cmujoco.CSim``'s options of the same names):
    ``lift_targets`` raises a target whose colliders would sink below ``terrain`` (None: flat y = 0) just
    enough (``clearance.lift_qpos``); ``track_velocity`` "root" | "all" makes the PD damp toward the
    target's velocity, the finite difference of this target and ``state.prev_target``
    (``clearance.target_velocity``; zero on the first frame after ``sim_init``), "none" toward rest;
    ``interpolate_targets`` moves the set point from ``state.prev_target`` to this target over the substeps
    (``clearance.substep_qpos``, as ``pomp simulate`` and ``CSim``; the first frame holds the target).
    ``root_scale`` (() traced, optional) multiplies the residual root limits for this frame (``pd_torques``)."""
    if track_velocity not in TRACK_VELOCITY:
        raise PompInputError(f"track_velocity={track_velocity!r}; expected one of {TRACK_VELOCITY}",
                             field="track_velocity")
    meta, m = sim.meta, sim.model
    pm, cfg = meta.pose_map, meta.config
    target = jax.tree_util.tree_map(jax.lax.stop_gradient, target)
    tq = pose_to_qpos(pm, target)
    if lift_targets:
        tq = lift_qpos(sim, tq, terrain, state.data)
    tv = None
    if track_velocity != "none":
        if state.prev_target is None:
            raise PompInputError("track_velocity needs state.prev_target (build the state with sim_init)",
                                 field="state.prev_target")
        tv = target_velocity(pm, state.prev_target, tq, meta.frame_dt, track_velocity)
        tv = jnp.where(state.frame > 0, tv, 0.0)
    dt = meta.frame_dt / cfg.substeps
    geoms = np.asarray(meta.collider_geoms)
    if interpolate_targets:
        if state.prev_target is None:
            raise PompInputError("interpolate_targets needs state.prev_target (build the state with sim_init)",
                                 field="state.prev_target")
        w = (jnp.arange(cfg.substeps) + 1).astype(tq.dtype) / cfg.substeps
        moving = jax.vmap(lambda wk: substep_qpos(pm, state.prev_target.astype(tq.dtype), tq, wk))(w)
        tqs = jnp.where(state.frame > 0, moving, tq[None])                    # (substeps, nq) set points
    else:
        tqs = jnp.broadcast_to(tq, (cfg.substeps, tq.shape[0]))
    dof_scale = pull_dof_scale(meta, pull)

    def sub(d, tq_k):
        qfrc = pd_torques(pm, sim.kp, sim.kd, d.qpos, d.qvel, tq_k, cfg.pd, target_qvel=tv, root_scale=root_scale,
                          dof_scale=dof_scale)
        ext = xfrc(m.nbody, state.frame, d.xpos, pushes, pull)
        d = d.replace(qfrc_applied=qfrc, xfrc_applied=ext)
        d = mjx.step(m, d)
        return d, (geom_contact_forces(m, d)[geoms], ext[:, :3])

    d, (forces, ext) = jax.lax.scan(sub, state.data, tqs)
    pose = qpos_to_pose(pm, d.qpos)
    # pushes / pulls count as contacts on the collider of the body they act on (as the object that bumps or
    # pulls would), like the perturbed training episodes (perturb_replay)
    forces = forces.sum(0) + jnp.asarray(push_onto_colliders(meta)) @ ext.sum(0)
    world = forces * dt @ jnp.asarray(C2M, forces.dtype)                         # (C, 3) canonical world, N s
    prev = None if state.prev_target is None else tq.astype(state.prev_target.dtype)
    out = (SimState(d, state.frame + 1, prev), pose, world)
    return jax.tree_util.tree_map(jax.lax.stop_gradient, out)

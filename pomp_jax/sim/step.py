"""One animation frame of simulation: PD toward a target pose, several MJX substeps, contact impulses.

``sim_step(sim, state, target) -> (state, pose, impulses, wrench)`` is pure, jittable and vmappable over characters
(``jax.vmap(sim_step, in_axes=(None, 0, 0))``). Its outputs (and the target it reads) pass through
``jax.lax.stop_gradient``: the simulator is a non-differentiable plug-in; gradients of surrounding code
(e.g. the network producing the target) are unaffected. Impulses are per collider, (C, 3) N s per frame,
in canonical WORLD axes (contacts with the terrain, plus pushes and pulls on the collider of the body they act
on); ``contacts.impulses_in_root_frame(impulses, root_yaw)`` turns them into the character's root
frame (heading only, the ``features.motion_features`` definition). The conversion is left to the caller on
purpose: the root frame's heading is defined by the facing of the whole pose (hips and shoulders), which the
data pipeline (``clip_features``) and the closed loop (``loop.facing_yaw``) compute; one conversion function
keeps the stored impulses and the loop's impulses in the same frame. ``wrench`` (``wrench.Wrench``, (K,) per
field): the external wrench on the root in every substep and whether a user's push or pull acted
(``wrench.RootWrench``, the same measure as ``cmujoco.CSim``'s).

The forces come from ``controller.Controller`` (its JAX path; ``cmujoco.CSim`` runs its NumPy path on the same
model); ``runner.MJXRunner`` is the batched interface around ``sim_step`` and ``faults.guarded_step``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pomp_jax.sim.character import C2M, Character
from pomp_jax.sim.clearance import lift_qpos
from pomp_jax.sim.contacts import geom_contact_forces
from pomp_jax.sim.controller import Controller, SetPoint
from pomp_jax.sim.pd import PDConfig, model_gains, with_root_damping
from pomp_jax.sim.perturb import Pull, Pushes, xfrc
from pomp_jax.sim.pose import Pose, PoseMap, make_pose_map, pose_to_qpos, qpos_to_pose
from pomp_jax.sim.scene import SceneConfig, build_model
from pomp_jax.sim.terrain import Terrain
from pomp_jax.sim.wrench import RootWrench, Wrench, user_force_active


@dataclass(frozen=True)
class SimConfig:
    """fps of the animation; ``substeps`` physics steps per frame (timestep = 1 / (fps * substeps)).
    ``pull_gain_scales``: while a ``Pull`` acts on a body, the PD torque (kp error and set-point velocity
    terms; the joint damping stays) of the first joint up the chain from that body is scaled by the first
    value, the next joint's by the second, ... (paper Sec. 4.2, target tracking: the pulled end effector's
    PD influence is removed and reduced proportionally on the related limbs; ``pull_dof_scales``).
    ``ground_offset`` (m): how far the simulator's floor lies below the dataset's ground, the shift ``pomp
    simulate`` applied to the training data (``pose.PoseMap.height_offset``; ``dataset_sim.stage_ground_offset``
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

    @functools.cached_property
    def root_wrench(self) -> RootWrench:
        """The external-wrench measure of this model (``wrench.RootWrench``)."""
        return RootWrench.of(self.mj_model)

    @property
    def frame_dt(self) -> float:
        return 1.0 / self.config.fps

    def controller(self, kp, kd, setpoint: SetPoint = SetPoint()) -> Controller:
        """The controller of this model with gains ``kp``, ``kd`` (nv,) (JAX arrays: its JAX path; NumPy:
        its NumPy path) and set-point conditioning ``setpoint``."""
        return Controller(self.pose_map, kp, kd, self.config.pd, substeps=self.config.substeps,
                          frame_dt=self.frame_dt, setpoint=setpoint,
                          pull_scales=self.pull_dof_scales if self.config.pull_gain_scales else None,
                          mj_model=self.mj_model)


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


def sim_meta(character: Character, mj: mujoco.MjModel, config: SimConfig = SimConfig()
             ) -> tuple[SimMeta, np.ndarray, np.ndarray]:
    """(static metadata, kp (nv,), kd (nv,)) of the compiled C model ``mj`` of ``character``: the root residual's
    damping from ``config.pd`` (``with_root_damping``), the joint gains (``model_gains``), written into the
    model's joint damping when ``damping_in_model``."""
    config = replace(config, pd=with_root_damping(config.pd, mj))
    pm = replace(make_pose_map(character, mj), height_offset=float(config.ground_offset))
    kp, kd = model_gains(mj, pm, character.spec.groups, character.skeleton.names, config.pd)
    if config.pd.damping_in_model:
        mj.dof_damping[:] = kd
    geoms = tuple(int(mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n)) for n in character.colliders)
    return SimMeta(pm, config, geoms, mj, character), kp, kd


def make_sim(character: Character, terrain: Terrain | None = None, config: SimConfig = SimConfig()) -> Sim:
    """Compile the scene (C model + MJX model) for ``character`` on ``terrain`` (None: flat plane)."""
    scene = SceneConfig(timestep=1.0 / (config.fps * config.substeps), iterations=config.iterations,
                        ls_iterations=config.ls_iterations, max_contact_points=config.max_contact_points)
    meta, kp, kd = sim_meta(character, build_model(character, terrain, scene), config)
    return Sim(mjx.put_model(meta.mj_model), jnp.asarray(kp, jnp.float32), jnp.asarray(kd, jnp.float32), meta)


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
             root_scale: jax.Array | None = None) -> tuple[SimState, Pose, jax.Array, Wrench]:
    """Advance one animation frame. Returns (state, simulated pose, impulses (C, 3) N s in canonical
    world axes (see ``impulses_in_root_frame``), the external wrench on the root per substep (``Wrench``,
    (K,) fields)).

    The controller (``meta.controller``, its JAX path) turns the target into forces each substep. Its
    set-point conditioning (static switches, off by default; ``controller.SetPoint``): ``lift_targets``
    raises a target whose colliders would sink below ``terrain`` (None: flat y = 0) just enough
    (``clearance.lift_qpos``); ``track_velocity`` "root" | "all" damps toward the finite difference of this
    target and ``state.prev_target`` (zero on the first frame after ``sim_init``), "none" toward rest;
    ``interpolate_targets`` moves the set point from ``state.prev_target`` to this target over the substeps
    (the first frame holds the target). ``root_scale`` (() traced, optional) multiplies the residual root
    limits for this frame."""
    meta, m = sim.meta, sim.model
    pm, cfg = meta.pose_map, meta.config
    ctrl = meta.controller(sim.kp, sim.kd, SetPoint(lift_targets, track_velocity, interpolate_targets))
    target = jax.tree_util.tree_map(jax.lax.stop_gradient, target)
    tq, tqs, tv = ctrl.set_points(pose_to_qpos(pm, target), state.prev_target, state.frame,
                                  lift=lambda q: lift_qpos(sim, q, terrain, state.data))
    dt = meta.frame_dt / cfg.substeps
    geoms = np.asarray(meta.collider_geoms)
    dof_scale = ctrl.dof_scale(pull)
    measure = meta.root_wrench

    def sub(d, tq_k):
        qfrc = ctrl.torques(d.qpos, d.qvel, tq_k, tv, root_scale=root_scale, dof_scale=dof_scale)
        ext = xfrc(m.nbody, state.frame, d.xpos, pushes, pull)
        d = d.replace(qfrc_applied=qfrc, xfrc_applied=ext)
        d = mjx.step(m, d)
        return d, (geom_contact_forces(m, d)[geoms], ext[:, :3], measure.ratios(d))

    d, (forces, ext, (w_force, w_torque)) = jax.lax.scan(sub, state.data, tqs)
    pushed = jnp.broadcast_to(user_force_active(state.frame, pushes, pull), w_force.shape)
    wrench = Wrench(w_force, w_torque, pushed)
    pose = qpos_to_pose(pm, d.qpos)
    # pushes / pulls count as contacts on the collider of the body they act on (as the object that bumps or
    # pulls would), like the perturbed training episodes (perturb_replay)
    forces = forces.sum(0) + jnp.asarray(push_onto_colliders(meta)) @ ext.sum(0)
    world = forces * dt @ jnp.asarray(C2M, forces.dtype)                         # (C, 3) canonical world, N s
    prev = None if state.prev_target is None else tq.astype(state.prev_target.dtype)
    out = (SimState(d, state.frame + 1, prev), pose, world, wrench)
    return jax.tree_util.tree_map(jax.lax.stop_gradient, out)

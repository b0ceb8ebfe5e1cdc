"""The one place where skeleton poses (canonical frame) are converted to and from MuJoCo qpos.

A ``Pose`` holds local joint rotations for ALL skeleton joints and the canonical world position of the
simulated root joint. Joints above the simulated root (e.g. Bandai's always-zero ``joint_Root``) are folded
into the root's world rotation on the way in and come back as identity; welded ("fixed") joints come back
at their reference rotation. Ball qpos = conj(q_ref) * q_local; free joint = (C2M p, Q_C2M * q_root_world).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.motion import rotations as R
from pomp_jax.sim.character import C2M, Q_C2M, Character


class Pose(NamedTuple):
    """root_pos (..., 3) metres, canonical world; rotations (..., J, 4) local unit quaternions (w, x, y, z)."""

    root_pos: jax.Array
    rotations: jax.Array


@dataclass(frozen=True)
class PoseMap:
    """Static index tables between skeleton joints and qpos/qvel (tuples, so it is hashable).

    ``height_offset`` (m): how far the simulator's floor lies below the dataset's ground. A prepared
    dataset puts its lowest foot joints at y = 0 (``canonical.canonicalize``) while the character's foot
    colliders reach below those joints, so ``pomp simulate`` raises each clip by its ``ground_m`` before
    tracking it and lowers the simulated poses back (``replay.Targets.ground``); a simulator in the
    closed loop does the same with one value: qpos root height = pose root y + ``height_offset``, and back.
    0 for the replay's own maps (it shifts per clip)."""

    num_joints: int
    root: int
    nq: int
    nv: int
    ancestors: tuple[int, ...]          # joints above the root, top-down
    ball: tuple[int, ...]               # skeleton joints with a ball joint
    ball_qadr: tuple[int, ...]
    ball_dadr: tuple[int, ...]
    ref: tuple[tuple[float, float, float, float], ...]   # (J, 4) reference local rotations
    height_offset: float = 0.0          # m, simulator floor below the dataset's ground (class doc)

    @property
    def ref_array(self) -> np.ndarray:
        return np.asarray(self.ref, dtype=np.float32)


def make_pose_map(character: Character, model: mujoco.MjModel) -> PoseMap:
    sk = character.skeleton
    ball = tuple(j for j, k in enumerate(character.kinds) if k == "ball")
    qadr, dadr = [], []
    for j in ball:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "j_" + sk.names[j])
        if jid < 0:
            raise PompInputError(f"model has no joint for {sk.names[j]!r}")
        qadr.append(int(model.jnt_qposadr[jid]))
        dadr.append(int(model.jnt_dofadr[jid]))
    anc, a = [], sk.parents[character.root]
    while a >= 0:
        anc.append(a)
        a = sk.parents[a]
    return PoseMap(sk.num_joints, character.root, int(model.nq), int(model.nv), tuple(reversed(anc)), ball,
                   tuple(qadr), tuple(dadr), tuple(tuple(float(x) for x in q) for q in character.ref_rotations))


def root_world_rotation(pm: PoseMap, rotations: jax.Array) -> jax.Array:
    """Canonical world rotation (4,) of the simulated root from local rotations (J, 4)."""
    q = jnp.array([1.0, 0.0, 0.0, 0.0], rotations.dtype)
    for a in pm.ancestors:
        q = R.quat_mul(q, rotations[a])
    return R.quat_mul(q, rotations[pm.root])


def pose_to_qpos(pm: PoseMap, pose: Pose) -> jax.Array:
    """Pose (canonical) -> qpos (nq,)."""
    rot = R.quat_normalize(jnp.asarray(pose.rotations, jnp.float32))
    if rot.shape != (pm.num_joints, 4) or jnp.shape(pose.root_pos) != (3,):
        raise PompInputError(f"pose shapes {jnp.shape(pose.root_pos)}, {rot.shape}; expected (3,), "
                             f"({pm.num_joints}, 4)", field="pose")
    qroot = R.quat_mul(jnp.asarray(Q_C2M, rot.dtype), root_world_rotation(pm, rot))
    qpos = jnp.zeros(pm.nq, rot.dtype)
    qpos = qpos.at[0:3].set(jnp.asarray(C2M, rot.dtype) @ jnp.asarray(pose.root_pos, rot.dtype))
    qpos = qpos.at[2].add(pm.height_offset)
    qpos = qpos.at[3:7].set(qroot)
    if pm.ball:
        ball = np.asarray(pm.ball)
        qb = R.quat_mul(R.quat_conj(jnp.asarray(pm.ref_array)[ball]), rot[ball])
        idx = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        qpos = qpos.at[idx].set(qb)
    return qpos


def qpos_to_pose(pm: PoseMap, qpos: jax.Array) -> Pose:
    """qpos (nq,) -> Pose (canonical)."""
    ref = jnp.asarray(pm.ref_array, qpos.dtype)
    rot = ref
    if pm.ancestors:
        rot = rot.at[np.asarray(pm.ancestors)].set(jnp.array([1.0, 0.0, 0.0, 0.0], qpos.dtype))
    rot = rot.at[pm.root].set(R.quat_normalize(R.quat_mul(R.quat_conj(jnp.asarray(Q_C2M, qpos.dtype)), qpos[3:7])))
    if pm.ball:
        ball = np.asarray(pm.ball)
        idx = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        rot = rot.at[ball].set(R.quat_normalize(R.quat_mul(ref[ball], qpos[idx])))
    root_pos = jnp.asarray(C2M.T, qpos.dtype) @ qpos[0:3].at[2].add(-pm.height_offset)
    return Pose(root_pos, rot)


def poses_to_qpos_np(pm: PoseMap, root_pos: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Batched float64 numpy ``pose_to_qpos``: root_pos (F, 3), rotations (F, J, 4) -> qpos (F, nq)."""
    rot = R.quat_normalize(np.asarray(rotations, np.float64))
    F = rot.shape[0]
    if rot.shape[1:] != (pm.num_joints, 4) or np.shape(root_pos) != (F, 3):
        raise PompInputError(f"pose shapes {np.shape(root_pos)}, {rot.shape}; expected (F, 3), "
                             f"(F, {pm.num_joints}, 4)", field="pose")
    qw = rot[:, pm.root]
    for a in reversed(pm.ancestors):
        qw = R.quat_mul(rot[:, a], qw)
    qpos = np.zeros((F, pm.nq))
    qpos[:, 0:3] = np.asarray(root_pos, np.float64) @ C2M.T
    qpos[:, 2] += pm.height_offset
    qpos[:, 3:7] = R.quat_mul(Q_C2M, qw)
    if pm.ball:
        ball = np.asarray(pm.ball)
        qb = R.quat_mul(R.quat_conj(np.asarray(pm.ref, np.float64)[ball]), rot[:, ball])
        idx = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        qpos[:, idx] = qb
    return qpos


def qpos_to_poses_np(pm: PoseMap, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched float64 numpy ``qpos_to_pose``: qpos (F, nq) -> (root_pos (F, 3), rotations (F, J, 4))."""
    qpos = np.asarray(qpos, np.float64)
    F = qpos.shape[0]
    ref = np.asarray(pm.ref, np.float64)
    rot = np.broadcast_to(ref, (F,) + ref.shape).copy()
    if pm.ancestors:
        rot[:, list(pm.ancestors)] = np.array([1.0, 0.0, 0.0, 0.0])
    rot[:, pm.root] = R.quat_normalize(R.quat_mul(R.quat_conj(Q_C2M), qpos[:, 3:7]))
    if pm.ball:
        ball = np.asarray(pm.ball)
        idx = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        rot[:, ball] = R.quat_normalize(R.quat_mul(ref[ball], qpos[:, idx]))
    root = qpos[:, 0:3].copy()
    root[:, 2] -= pm.height_offset
    return root @ C2M, rot

"""The controller: a target pose -> generalised forces (MuJoCo ``qfrc_applied``) for every physics substep.

Today's law is the PD servo of paper eq. (1), tau = kp (q* - q) + kd (qdot* - qdot) per ball-joint dof (the
error is the axis-angle of conj(q) q* in the child frame, MuJoCo's ball-dof frame), plus a residual root
force / torque PD toward the target root pose whose norms are bounded (``PDConfig.root_force_limit`` /
``root_torque_limit`` times ``root_scale``; a limit of 0 stays off). With ``PDConfig.damping_in_model`` the
-kd qdot term is MuJoCo's joint damping (implicit in its Euler integrator) and only +kd qdot* is added here.

The set point of each frame is conditioned (``SetPoint``): lifted out of the terrain (``lift_targets``), its
velocity q_dot* the finite difference of consecutive targets (``track_velocity`` "root": the root's horizontal
and rotational components only; "all": every dof; "none": toward rest), and moved from the previous frame's
target to this one over the substeps (``interpolate_targets``). A pull scales the joints' kp and set-point
velocity torques up the pulled limb (``dof_scale``, rows of ``step.pull_dof_scales``).

Two paths of the same law, pinned by ``tests/test_twins.py``: JAX (``set_points``, ``torques``, ``dof_scale``;
pure, jittable, what ``step.sim_step`` runs) and float64 NumPy / C MuJoCo (``set_points_np``, ``torques_np``,
``dof_scale_np``; no JAX dispatch per substep, what ``cmujoco.CSim`` runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.motion import rotations as R
from pomp_jax.sim.clearance import TRACK_VELOCITY, substep_qpos, substep_targets, target_velocity
from pomp_jax.sim.pd import PDConfig
from pomp_jax.sim.perturb import Pull
from pomp_jax.sim.pose import PoseMap


@dataclass(frozen=True)
class SetPoint:
    """Set-point conditioning (module doc); all off by default."""

    lift_targets: bool = False
    track_velocity: str = "none"          # "none" | "root" | "all"
    interpolate_targets: bool = False

    def __post_init__(self):
        if self.track_velocity not in TRACK_VELOCITY:
            raise PompInputError(f"track_velocity={self.track_velocity!r}; expected one of {TRACK_VELOCITY}",
                                 field="track_velocity")


class Controller:
    """PD + bounded root residual + set-point conditioning for one character model (module doc).

    ``pm``: the pose map; ``kp``, ``kd`` (nv,) gains (JAX arrays for the JAX path, NumPy for the NumPy path);
    ``pd``: the law's config; ``substeps`` physics steps per frame of ``frame_dt`` s; ``pull_scales``
    (nbody, nv): PD scale rows per pulled body (None: pulls do not scale the PD); ``mj_model``: the compiled
    C model (needed by the NumPy path's set points)."""

    def __init__(self, pm: PoseMap, kp, kd, pd: PDConfig, *, substeps: int, frame_dt: float,
                 setpoint: SetPoint = SetPoint(), pull_scales: np.ndarray | None = None,
                 mj_model: mujoco.MjModel | None = None):
        self.pm, self.kp, self.kd, self.pd = pm, kp, kd, pd
        self.substeps, self.frame_dt, self.setpoint = int(substeps), float(frame_dt), setpoint
        self.pull_scales, self.mj_model = pull_scales, mj_model
        self.qi = np.asarray(pm.ball_qadr, np.int64)[:, None] + np.arange(4)[None]       # (nball, 4)
        self.di = np.asarray(pm.ball_dadr, np.int64)[:, None] + np.arange(3)[None]       # (nball, 3)
        self._np = None                # float64 gain tables of the NumPy path, built on its first call

    # ----------------------------------------------------------------------------------------- JAX path

    def set_points(self, tq: jax.Array, prev_target: jax.Array | None, frame: jax.Array,
                   lift: Callable[[jax.Array], jax.Array] | None = None):
        """(target qpos after the lift (nq,), set points (substeps, nq), target velocity (nv,) or None) for
        target qpos ``tq`` (nq,). ``prev_target``: the last target stepped toward; on ``frame`` 0 the set
        point holds ``tq`` and the velocity is zero. ``lift``: qpos -> lifted qpos (used with
        ``lift_targets``)."""
        sp, K = self.setpoint, self.substeps
        if sp.lift_targets:
            tq = lift(tq)
        tv = None
        if sp.track_velocity != "none":
            if prev_target is None:
                raise PompInputError("track_velocity needs state.prev_target (build the state with sim_init)",
                                     field="state.prev_target")
            tv = target_velocity(self.pm, prev_target, tq, self.frame_dt, sp.track_velocity)
            tv = jnp.where(frame > 0, tv, 0.0)
        if sp.interpolate_targets:
            if prev_target is None:
                raise PompInputError("interpolate_targets needs state.prev_target (build the state with sim_init)",
                                     field="state.prev_target")
            w = (jnp.arange(K) + 1).astype(tq.dtype) / K
            moving = jax.vmap(lambda wk: substep_qpos(self.pm, prev_target.astype(tq.dtype), tq, wk))(w)
            tqs = jnp.where(frame > 0, moving, tq[None])
        else:
            tqs = jnp.broadcast_to(tq, (K, tq.shape[0]))
        return tq, tqs, tv

    def dof_scale(self, pull: Pull | None) -> jax.Array | None:
        """(nv,) product of the active pulls' rows of ``pull_scales`` (None without a pull)."""
        if pull is None or pull.body.shape[0] == 0 or self.pull_scales is None:
            return None
        rows = jnp.asarray(self.pull_scales)[pull.body]                                   # (K, nv)
        return jnp.prod(jnp.where(jnp.asarray(pull.active)[:, None], rows, 1.0), axis=0)

    def torques(self, qpos: jax.Array, qvel: jax.Array, target_qpos: jax.Array,
                target_qvel: jax.Array | None = None, root_scale: jax.Array | None = None,
                dof_scale: jax.Array | None = None) -> jax.Array:
        """Generalised forces (nv,) in MuJoCo's dof frames for qpos / target (nq,), qvel (nv,);
        ``target_qvel`` (nv,) the set point's velocity (None: rest), ``root_scale`` () multiplies the
        residual root limits, ``dof_scale`` (nv,) scales the joints' kp and set-point velocity torques."""
        pm, kp, kd, config = self.pm, self.kp, self.kd, self.pd
        qfrc = jnp.zeros(pm.nv, qpos.dtype)
        if pm.ball:
            qi, di = self.qi, self.di
            err = R.quat_to_axis_angle(R.quat_mul(R.quat_conj(qpos[qi]), target_qpos[qi]))     # (B, 3) child frame
            tau = kp[di] * err
            if not config.damping_in_model:
                tau = tau - kd[di] * qvel[di]
            if target_qvel is not None:
                tau = tau + kd[di] * target_qvel[di]
            if dof_scale is not None:
                tau = tau * dof_scale[di]
            qfrc = qfrc.at[di].set(tau)
        tv = jnp.zeros_like(qvel) if target_qvel is None else target_qvel
        rs = 1.0 if root_scale is None else root_scale
        if config.root_force_limit > 0:
            f = config.root_kp_pos * (target_qpos[0:3] - qpos[0:3]) + config.root_kd_pos * (tv[0:3] - qvel[0:3])
            qfrc = qfrc.at[0:3].set(_clip_norm(f, config.root_force_limit * rs))
        if config.root_torque_limit > 0:
            q = qpos[3:7]
            e = R.quat_to_axis_angle(R.quat_mul(target_qpos[3:7], R.quat_conj(q)))             # world frame
            w = R.quat_rotate(q, qvel[3:6] - tv[3:6])                                           # body -> world
            t = _clip_norm(config.root_kp_rot * e - config.root_kd_rot * w, config.root_torque_limit * rs)
            qfrc = qfrc.at[3:6].set(R.quat_rotate(R.quat_conj(q), t))
        return qfrc

    # --------------------------------------------------------------------------- float64 NumPy path

    def set_points_np(self, tq: np.ndarray, prev_target: np.ndarray | None,
                      lift: Callable[[np.ndarray], np.ndarray] | None = None,
                      track_velocity: str | None = None):
        """``set_points`` in float64 NumPy (MuJoCo's ``mj_differentiatePos`` / ``mj_integratePos``):
        (target qpos after the lift (nq,), set points (substeps, nq), target velocity (nv,) or None).
        ``prev_target`` None (the first frame): the set point holds ``tq``, the velocity is zero.
        ``track_velocity`` overrides the configured mode for this frame."""
        sp, K, model = self.setpoint, self.substeps, self.mj_model
        mode = sp.track_velocity if track_velocity is None else track_velocity
        tq = np.array(tq, np.float64, copy=True)
        if sp.lift_targets:
            tq = lift(tq)
        if sp.interpolate_targets and prev_target is not None:
            tqs = substep_targets(model, prev_target, tq, K, self.frame_dt)
        else:
            tqs = (tq,) * K
        tv = None
        if mode != "none":
            tv = np.zeros(model.nv)
            if prev_target is not None:
                mujoco.mj_differentiatePos(model, tv, self.frame_dt, prev_target, tq)
            if mode == "root":
                tv[2] = 0.0          # horizontal root motion and root rotation only
                tv[6:] = 0.0
        return tq, tqs, tv

    def dof_scale_np(self, pull: Pull | None) -> np.ndarray | None:
        """``dof_scale`` in NumPy for ONE character."""
        if pull is None or np.shape(pull.body)[0] == 0 or self.pull_scales is None:
            return None
        rows = np.asarray(self.pull_scales)[np.asarray(pull.body)]
        return np.prod(np.where(np.asarray(pull.active)[:, None], rows, 1.0), axis=0)

    def torques_np(self, qpos: np.ndarray, qvel: np.ndarray, target_qpos: np.ndarray,
                   target_qvel: np.ndarray | None = None, root_scale: float = 1.0,
                   dof_scale: np.ndarray | None = None) -> np.ndarray:
        """``torques`` in float64 NumPy (MuJoCo's ``mju_subQuat`` for the quaternion errors)."""
        cfg = self.pd
        if self._np is None:
            di = self.di.reshape(-1)
            self._np = (di, np.asarray(self.kp, np.float64)[di], np.asarray(self.kd, np.float64)[di],
                        [(int(a), int(b)) for a, b in zip(self.pm.ball_qadr, self.pm.ball_dadr)],
                        np.zeros((len(self.pm.ball), 3)))
        di, kp_b, kd_b, adr, err = self._np
        qfrc = np.zeros(self.pm.nv)
        for k, (qa, da) in enumerate(adr):
            # mju_subQuat(res, qa, qb): qb * exp(res) = qa, i.e. res = log(conj(q) q*) in the child frame
            mujoco.mju_subQuat(err[k], target_qpos[qa:qa + 4], qpos[qa:qa + 4])
        if adr:
            tau = kp_b * err.reshape(-1)
            if not cfg.damping_in_model:
                tau -= kd_b * qvel[di]
            if target_qvel is not None:
                tau += kd_b * target_qvel[di]
            if dof_scale is not None:
                tau *= dof_scale[di]
            qfrc[di] = tau
        dv = qvel if target_qvel is None else qvel - target_qvel
        if cfg.root_force_limit > 0:
            f = cfg.root_kp_pos * (target_qpos[0:3] - qpos[0:3]) - cfg.root_kd_pos * dv[0:3]
            qfrc[0:3] = _np_clip_norm(f, cfg.root_force_limit * root_scale)
        if cfg.root_torque_limit > 0:
            # the JAX path's world torque kp log(t conj(q)) - kd w_world, clipped, rotated into the body frame,
            # is in the body frame kp log(conj(q) t) - kd qvel[3:6] (the norm clip is rotation invariant)
            e = np.zeros(3)
            mujoco.mju_subQuat(e, target_qpos[3:7], qpos[3:7])
            qfrc[3:6] = _np_clip_norm(cfg.root_kp_rot * e - cfg.root_kd_rot * dv[3:6],
                                      cfg.root_torque_limit * root_scale)
        return qfrc


def _clip_norm(v, limit):
    n = jnp.linalg.norm(v)
    return v * jnp.where(n > limit, limit / jnp.maximum(n, 1e-12), 1.0)


def _np_clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.sqrt(v @ v))
    return v * (limit / n) if n > limit else v


__all__ = ["SetPoint", "Controller"]

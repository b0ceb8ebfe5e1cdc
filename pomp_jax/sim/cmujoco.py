"""The same scene stepped with C MuJoCo (offline replay, reference for MJX tests and benchmarks).

``CSim`` mirrors ``sim_step``: same MJCF, same PD law (``pd.NumpyPD``, the float64 numpy twin of
``pd.pd_torques``, via ``qfrc_applied``; kd as joint damping), same substeps and contact-impulse definition,
numpy in and out. ``rollout_passive`` runs many uncontrolled characters with ``mujoco.rollout``
(throughput reference).
"""

from __future__ import annotations

import mujoco
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.sim.character import C2M
from pomp_jax.sim.contacts import c_geom_contact_forces
from pomp_jax.sim.faults import FaultConfig
from pomp_jax.sim.pd import NumpyPD
from pomp_jax.sim.perturb import xfrc_np
from pomp_jax.sim.pose import Pose, poses_to_qpos_np, qpos_to_poses_np
from pomp_jax.sim.step import Sim, pull_dof_scale_np, push_onto_colliders


class CSim:
    """C MuJoCo twin of an MJX ``Sim`` (float64)."""

    def __init__(self, sim: Sim, *, terrain=None, lift_targets: bool = False, track_velocity: str = "none",
                 interpolate_targets: bool = False):
        """``lift_targets``: raise a target pose whose colliders would sink below ``terrain`` (None: flat
        y = 0) just enough, as the mocap replay does (``SimulateConfig.lift_penetration``): a PD target in
        the ground makes the contact solver launch the body. ``track_velocity``: the PD damps toward the
        target's velocity (the finite difference of consecutive targets, as ``pomp simulate`` does with the
        mocap: ``SimulateConfig.track_velocity``) instead of toward rest; without it the damping (and the root
        residual's) brakes every motion of a moving set point. ``"root"``: only the root's horizontal and
        rotational velocity (for set points that jitter from frame to frame, such as a generator's output,
        whose finite differences would turn the joint damping and the vertical root term into kicks).
        ``interpolate_targets``: the set point moves from the previous frame's target to this one over the
        substeps (``clearance.substep_targets``, as ``pomp simulate`` does) instead of jumping to it."""
        if track_velocity not in ("none", "root", "all"):
            raise PompInputError(f"track_velocity={track_velocity!r}; expected 'none', 'root' or 'all'",
                                 field="track_velocity")
        self.sim = sim
        self.track_velocity = track_velocity
        self.interpolate_targets = interpolate_targets
        self._prev_target = None
        self.terrain = terrain
        self.lift_targets = lift_targets
        self.model = sim.meta.mj_model
        self.data = mujoco.MjData(self.model)
        self.pm = sim.meta.pose_map
        self.cfg = sim.meta.config
        self.kp = np.asarray(sim.kp, np.float64)
        self.frame = 0
        self._geoms = np.asarray(sim.meta.collider_geoms)
        self._pd = NumpyPD(self.pm, np.asarray(sim.kp), np.asarray(sim.kd), self.cfg.pd)
        self._onto = push_onto_colliders(sim.meta).astype(np.float64)          # (C, nbody)
        self._scratch = mujoco.MjData(self.model)      # kinematics of lifted targets, off the simulated data

    def _to_qpos(self, pose: Pose) -> np.ndarray:
        return poses_to_qpos_np(self.pm, np.asarray(pose.root_pos, np.float64)[None],
                                np.asarray(pose.rotations, np.float64)[None])[0]

    def reset(self, pose: Pose, qvel=None) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self._to_qpos(pose)
        if qvel is not None:
            self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        self.frame = 0
        self._prev_target = None

    def step(self, target: Pose, pushes=None, pull=None, root_scale: float = 1.0):
        """One animation frame; returns (pose, impulses (C, 3) N s in canonical world axes, as ``sim_step``).
        ``pushes`` / ``pull`` (``sim.perturb``, this character's, unbatched) act through ``xfrc_applied`` on
        the frames they name and count as impulses on the collider they act on, as in ``sim_step``.
        ``root_scale`` multiplies the residual root limits for this frame (``sim_step``'s)."""
        tq = self._to_qpos(target)
        if self.lift_targets:
            from pomp_jax.sim.clearance import clearance

            tq[2] += max(0.0, -float(clearance(self.model, tq[None], self._geoms, self.terrain,
                                               data=self._scratch)[0]))
        tv = None
        prev = self._prev_target
        self._prev_target = tq.copy()
        K = self.cfg.substeps
        if self.interpolate_targets and prev is not None:
            from pomp_jax.sim.clearance import substep_targets

            tqs = substep_targets(self.model, prev, tq, K, self.sim.meta.frame_dt)
        else:
            tqs = (tq,) * K
        if self.track_velocity != "none":
            tv = np.zeros(self.model.nv)
            if prev is not None:
                mujoco.mj_differentiatePos(self.model, tv, self.sim.meta.frame_dt, prev, tq)
            if self.track_velocity == "root":
                tv[2] = 0.0          # horizontal root motion and root rotation only (see __init__)
                tv[6:] = 0.0
        dof_scale = pull_dof_scale_np(self.sim.meta, pull)
        dt = self.model.opt.timestep
        acc = np.zeros((len(self._geoms), 3))
        ext_sum = np.zeros((self.model.nbody, 3))
        perturbed = pushes is not None or pull is not None
        for k in range(K):
            self.data.qfrc_applied[:] = self._pd(self.data.qpos, self.data.qvel, tqs[k], tv, root_scale, dof_scale)
            if perturbed:
                ext = xfrc_np(self.model.nbody, self.frame, self.data.xpos, pushes, pull)
                self.data.xfrc_applied[:] = ext
                ext_sum += ext[:, :3]
            mujoco.mj_step(self.model, self.data)
            if self.data.ncon:
                acc += c_geom_contact_forces(self.model, self.data)[self._geoms] * dt
        if perturbed:
            self.data.xfrc_applied[:] = 0.0
            acc += self._onto @ ext_sum * dt
        self.frame += 1
        root_pos, rot = qpos_to_poses_np(self.pm, self.data.qpos[None])
        return Pose(root_pos[0], rot[0]), acc @ C2M

    def _instability_warnings(self) -> int:
        w = self.data.warning
        return int(sum(w[k].number for k in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                              mujoco.mjtWarning.mjWARN_BADQACC)))

    def guarded_step(self, target: Pose, pushes=None, pull=None, config: FaultConfig = FaultConfig(),
                     root_scale: float = 1.0):
        """``step`` that never leaves a bad state (as ``sim.faults.guarded_step``): when the new state is
        non-finite or exploded, the pre-step state is restored with zero velocity and the previous pose and
        zero impulses are returned. Returns (pose, impulses, failed)."""
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        saved = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, saved, spec)
        old = qpos_to_poses_np(self.pm, self.data.qpos[None].copy())
        warned = self._instability_warnings()
        pose, imp = self.step(target, pushes, pull, root_scale)
        q, v = self.data.qpos, self.data.qvel
        bad = (self._instability_warnings() > warned               # MuJoCo reset the data itself
               or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)))
               or np.max(np.abs(np.nan_to_num(v))) > config.max_qvel
               or np.max(np.abs(np.nan_to_num(q[:3]))) > config.max_height)
        if not bad:
            return pose, imp, False
        mujoco.mj_setState(self.model, self.data, saved, spec)
        self.data.qvel[:] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        return Pose(old[0][0], old[1][0]), np.zeros_like(imp), True


def rollout_passive(model: mujoco.MjModel, qpos0: np.ndarray, nsteps: int, nthread: int = 2) -> np.ndarray:
    """Passive (uncontrolled) states of B characters for ``nsteps`` from qpos0 (B, nq) with
    ``mujoco.rollout`` on ``nthread`` threads: a throughput reference. Returns (B, nsteps, nstate)."""
    from mujoco import rollout

    B = qpos0.shape[0]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(model)
    init = np.zeros((B, mujoco.mj_stateSize(model, spec)))
    for b in range(B):
        mujoco.mj_resetData(model, d)
        d.qpos[:] = qpos0[b]
        mujoco.mj_getState(model, d, init[b], spec)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    state, _ = rollout.rollout(model, datas, init, np.zeros((B, nsteps, model.nu)), nstep=nsteps)
    return state

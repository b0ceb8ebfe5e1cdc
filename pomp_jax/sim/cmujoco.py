"""The same scene stepped with C MuJoCo (offline replay, reference for MJX tests and benchmarks).

``CSim`` mirrors ``sim_step``: same MJCF, same PD law (``pd.NumpyPD``, the float64 numpy twin of
``pd.pd_torques``, via ``qfrc_applied``; kd as joint damping), same substeps and contact-impulse definition,
numpy in and out. ``rollout_passive`` runs many uncontrolled characters with ``mujoco.rollout``
(throughput reference).
"""

from __future__ import annotations

import mujoco
import numpy as np

from pomp_jax.sim.character import C2M
from pomp_jax.sim.contacts import c_geom_contact_forces
from pomp_jax.sim.pd import NumpyPD
from pomp_jax.sim.pose import Pose, poses_to_qpos_np, qpos_to_poses_np
from pomp_jax.sim.step import Sim


class CSim:
    """C MuJoCo twin of an MJX ``Sim`` (float64)."""

    def __init__(self, sim: Sim):
        self.sim = sim
        self.model = sim.meta.mj_model
        self.data = mujoco.MjData(self.model)
        self.pm = sim.meta.pose_map
        self.cfg = sim.meta.config
        self.kp = np.asarray(sim.kp, np.float64)
        self.frame = 0
        self._geoms = np.asarray(sim.meta.collider_geoms)
        self._pd = NumpyPD(self.pm, np.asarray(sim.kp), np.asarray(sim.kd), self.cfg.pd)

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

    def step(self, target: Pose):
        """One animation frame; returns (pose, impulses (C, 3) N s in canonical world axes, as ``sim_step``)."""
        tq = self._to_qpos(target)
        dt = self.model.opt.timestep
        acc = np.zeros((len(self._geoms), 3))
        for _ in range(self.cfg.substeps):
            self.data.qfrc_applied[:] = self._pd(self.data.qpos, self.data.qvel, tq)
            mujoco.mj_step(self.model, self.data)
            if self.data.ncon:
                acc += c_geom_contact_forces(self.model, self.data)[self._geoms] * dt
        self.frame += 1
        root_pos, rot = qpos_to_poses_np(self.pm, self.data.qpos[None])
        return Pose(root_pos[0], rot[0]), acc @ C2M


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

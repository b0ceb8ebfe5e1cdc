"""One character in C MuJoCo (float64): the per-character engine of ``runner.CRunner``.

``CSim`` steps the same MJCF as MJX with the controller's float64 NumPy law (``pd_batch.batch_torques`` for
one character: ``controller.Controller.torques_np`` vectorised, via ``qfrc_applied``; kd as joint damping),
the same substeps, set-point conditioning, pushes / pulls, contact-impulse definition and external-wrench
measure (``wrench.RootWrench``) as ``step.sim_step`` (``tests/test_twins.py`` pins the two). A frame of b
engines is ``step_frame`` (``guarded_frame`` behind the fault check ``check_states``): ``begin_frame`` ->
``substep`` x K -> ``end_frame`` per engine, with the targets' clearance, the controller's law and the wrench
measure computed for all b at once between the substeps; ``CSim.step_qpos`` is that frame for b = 1 and
``cbatch.CBatch`` for a thread's share of a batch, so both step the same motion. ``rollout_passive`` runs many
uncontrolled characters with ``mujoco.rollout`` (throughput reference).
"""

from __future__ import annotations

from functools import partial

import mujoco
import numpy as np
from mujoco import rollout

from pomp_jax.sim.character import C2M
from pomp_jax.sim.clearance import clearance
from pomp_jax.sim.contacts import c_geom_contact_forces_batch
from pomp_jax.sim.controller import SetPoint
from pomp_jax.sim.faults import FaultConfig
from pomp_jax.sim.pd_batch import batch_torques
from pomp_jax.sim.perturb import xfrc_np
from pomp_jax.sim.pose import Pose, poses_to_qpos_np, qpos_to_poses_np
from pomp_jax.sim.step import Sim, SimMeta, push_onto_colliders
from pomp_jax.sim.wrench import Wrench, user_force_active_np


_INSTABILITY = np.array([int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQVEL),
                         int(mujoco.mjtWarning.mjWARN_BADQACC)])          # warnings after which MuJoCo reset


class CSim:
    """One character of a ``SimMeta`` model with gains ``kp``, ``kd`` (nv,) in C MuJoCo; ``terrain`` (None:
    flat y = 0) is what ``setpoint.lift_targets`` lifts the targets out of. Holds its ``MjData``, the frame
    count since the last reset, the last target stepped toward (``prev_target``, the set points' origin) and
    the external wrench on the root in each physics step of the last frame (``wrench``, (K,) fields)."""

    def __init__(self, meta: SimMeta, kp, kd, *, terrain=None, setpoint: SetPoint = SetPoint()):
        self.meta, self.model, self.pm, self.cfg = meta, meta.mj_model, meta.pose_map, meta.config
        self.terrain = terrain
        self.controller = meta.controller(np.asarray(kp), np.asarray(kd), setpoint)
        self.data = mujoco.MjData(self.model)
        self.frame = 0
        self.prev_target: np.ndarray | None = None
        self._geoms = np.asarray(meta.collider_geoms)
        self._onto = push_onto_colliders(meta).astype(np.float64)          # (C, nbody)
        self._scratch = mujoco.MjData(self.model)      # kinematics of lifted targets, off the simulated data
        self._measure = meta.root_wrench
        k = self.controller.substeps
        self.wrench = Wrench(np.zeros(k), np.zeros(k), np.zeros(k, bool))

    @classmethod
    def of(cls, sim: Sim, *, terrain=None, lift_targets: bool = False, track_velocity: str = "none",
           interpolate_targets: bool = False) -> "CSim":
        """The C MuJoCo twin of an MJX ``Sim`` with the given set-point conditioning (``SetPoint``)."""
        return cls(sim.meta, sim.kp, sim.kd, terrain=terrain,
                   setpoint=SetPoint(lift_targets, track_velocity, interpolate_targets))

    def to_qpos(self, pose: Pose) -> np.ndarray:
        return poses_to_qpos_np(self.pm, np.asarray(pose.root_pos, np.float64)[None],
                                np.asarray(pose.rotations, np.float64)[None])[0]

    def pose(self) -> Pose:
        """The simulated pose (canonical, float64)."""
        root_pos, rot = qpos_to_poses_np(self.pm, self.data.qpos[None].copy())
        return Pose(root_pos[0], rot[0])

    def reset_qpos(self, qpos: np.ndarray, qvel: np.ndarray | None = None,
                   prev_target: np.ndarray | None = None) -> None:
        """State ``qpos`` (nq,) with velocity ``qvel`` (nv,) (None: zero), frame 0. ``prev_target`` (nq,): the
        first step's set points start there and its target velocity is taken from it (None: they hold)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        if qvel is not None:
            self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        self.frame = 0
        self.prev_target = None if prev_target is None else np.array(prev_target, np.float64, copy=True)

    def reset(self, pose: Pose, qvel=None) -> None:
        self.reset_qpos(self.to_qpos(pose), qvel)

    def _lift(self, tq: np.ndarray) -> np.ndarray:
        tq[2] += max(0.0, -float(clearance(self.model, tq[None], self._geoms, self.terrain, data=self._scratch)[0]))
        return tq

    def step_qpos(self, target_qpos: np.ndarray, pushes=None, pull=None, root_scale: float = 1.0,
                  track_velocity: str | None = None) -> np.ndarray:
        """One animation frame toward target qpos (nq,); returns impulses (C, 3) N s in canonical world axes
        (contacts summed over the substeps, plus pushes / pulls on the collider of the body they act on, as
        ``sim_step``; the frame's external wrench on the root is left in ``self.wrench``). ``pushes`` /
        ``pull`` (``sim.perturb``, this character's, unbatched) act through ``xfrc_applied`` on the frames they
        name; ``root_scale`` multiplies the residual root limits; ``track_velocity`` overrides the set point's
        velocity mode for this frame. (``step_frame`` for this one engine.)"""
        return step_frame((self,), np.asarray(target_qpos, np.float64)[None], (pushes,), (pull,),
                          np.array([root_scale], np.float64), track_velocity)[0]

    # the frame in three parts, so that ``step_frame`` computes the torques and measures of every character at once

    def begin_frame(self, target_qpos: np.ndarray, pushes=None, pull=None, track_velocity: str | None = None,
                    lift=None):
        """Start a frame toward target qpos (nq,): its set points (substeps, nq), target velocity (nv,) or None
        and dof scale (nv,) or None (the controller's NumPy path); resets the frame's push accumulator. ``lift``:
        the set point's lift (qpos -> qpos; None: this engine's own, ``clearance`` of that one qpos)."""
        ctrl = self.controller
        tq, tqs, tv = ctrl.set_points_np(target_qpos, self.prev_target, self._lift if lift is None else lift,
                                         track_velocity)
        self.prev_target = tq.copy()
        self._pushes, self._pull = pushes, pull
        self._ext_sum = np.zeros((self.model.nbody, 3))
        return tqs, tv, ctrl.dof_scale_np(pull)

    def substep(self, k: int, qfrc: np.ndarray) -> None:
        """Physics substep ``k`` of the frame with generalised forces ``qfrc`` (nv,) in ``qfrc_applied``: the
        frame's pushes / pulls in ``xfrc_applied``, ``mj_step`` (the contact forces and the wrench measure are
        ``step_frame``'s, for all engines at once)."""
        d = self.data
        d.qfrc_applied[:] = qfrc
        if self._pushes is not None or self._pull is not None:
            ext = xfrc_np(self.model.nbody, self.frame, d.xpos, self._pushes, self._pull)
            d.xfrc_applied[:] = ext
            self._ext_sum += ext[:, :3]
        mujoco.mj_step(self.model, d)

    def end_frame(self, force: np.ndarray, torque: np.ndarray, acc: np.ndarray) -> np.ndarray:
        """Close the frame whose substeps' external-wrench ratios were ``force``, ``torque`` (K,) and whose
        colliders' contact forces summed over the substeps ``acc`` (C, 3) N, MuJoCo world axes: its wrench into
        ``self.wrench``, frame + 1; returns the impulses (C, 3) N s in canonical world axes."""
        pushes, pull = self._pushes, self._pull
        perturbed = pushes is not None or pull is not None
        if perturbed:
            self.data.xfrc_applied[:] = 0.0
            acc = acc + self._onto @ self._ext_sum
        pushed = perturbed and user_force_active_np(self.frame, pushes, pull)
        self.wrench = Wrench(force, torque, np.full(self.controller.substeps, pushed))
        self.frame += 1
        self._pushes = self._pull = None
        return (acc * self.model.opt.timestep) @ C2M

    def step(self, target: Pose, pushes=None, pull=None, root_scale: float = 1.0):
        """``step_qpos`` toward a canonical pose; returns (pose, impulses (C, 3))."""
        imp = self.step_qpos(self.to_qpos(target), pushes, pull, root_scale)
        return self.pose(), imp

    def _instability_warnings(self) -> int:
        return int(self.data.warning.number[_INSTABILITY].sum())

    def guarded_step_qpos(self, target_qpos: np.ndarray, pushes=None, pull=None,
                          config: FaultConfig = FaultConfig(), root_scale: float = 1.0,
                          track_velocity: str | None = None) -> tuple[np.ndarray, bool]:
        """``step_qpos`` that never leaves a bad state (as ``faults.guarded_step``): when the new state is
        non-finite, exploded (``config``) or reset by MuJoCo, the pre-step state is restored with zero
        velocity and zero impulses are returned. Returns (impulses (C, 3), failed)."""
        imps, bad = guarded_frame((self,), np.asarray(target_qpos, np.float64)[None], (pushes,), (pull,),
                                  np.array([root_scale], np.float64), track_velocity, config)
        return imps[0], bool(bad[0])

    def save_state(self) -> tuple[np.ndarray, int]:
        """(full physics state, instability warning count): what ``check_state`` restores."""
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        saved = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, saved, spec)
        return saved, self._instability_warnings()

    def check_state(self, saved: tuple[np.ndarray, int], imp: np.ndarray,
                    config: FaultConfig = FaultConfig()) -> tuple[np.ndarray, bool]:
        """After a frame from ``saved`` (``save_state``): (imp, False) when the state is good, else the saved
        state restored with zero velocity and (zero impulses, True)."""
        imps, bad = check_states((self,), (saved,), np.array(imp)[None], config)
        return imps[0], bool(bad[0])

    def restore(self, state: np.ndarray) -> None:
        """The full physics state ``state`` (``save_state``'s first part) with zero velocity."""
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.data.qvel[:] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def guarded_step(self, target: Pose, pushes=None, pull=None, config: FaultConfig = FaultConfig(),
                     root_scale: float = 1.0):
        """``guarded_step_qpos`` toward a canonical pose; returns (pose, impulses (C, 3), failed)."""
        imp, bad = self.guarded_step_qpos(self.to_qpos(target), pushes, pull, config, root_scale)
        return self.pose(), imp, bad


def _lift_by(c: float, tq: np.ndarray) -> np.ndarray:
    """``CSim._lift`` with the clearance ``c`` of ``tq`` already computed."""
    tq[2] += max(0.0, -c)
    return tq


def step_frame(sims, target_qpos: np.ndarray, pushes=None, pull=None, root_scale: np.ndarray | None = None,
               track_velocity: str | None = None) -> np.ndarray:
    """One frame of the engines ``sims`` (b ``CSim`` of one model and controller) toward target qpos (b, nq)
    float64: ``CSim.step_qpos`` of each, with the work that is not ``mj_step`` done for all b at once (the
    targets' clearance, the controller's law ``batch_torques``, the wrench measure). ``pushes`` / ``pull``:
    b per-character values or None; ``root_scale`` (b,). Returns the impulses (b, C, 3)."""
    first, b = sims[0], len(sims)
    ctrl, model = first.controller, first.model
    pushes, pull = (None,) * b if pushes is None else pushes, (None,) * b if pull is None else pull
    lifts = (None,) * b
    if ctrl.setpoint.lift_targets:
        c = clearance(model, target_qpos, first._geoms, first.terrain, data=first._scratch)
        lifts = [partial(_lift_by, float(cj)) for cj in c]
    starts = [s.begin_frame(target_qpos[j], pushes[j], pull[j], track_velocity, lifts[j]) for j, s in enumerate(sims)]
    tqs = np.stack([st[0] for st in starts], 1)                                 # (K, b, nq)
    tv = None if starts[0][1] is None else np.stack([st[1] for st in starts])
    scales = [st[2] for st in starts]
    dof = None if all(d is None for d in scales) else np.stack(
        [np.ones(ctrl.pm.nv) if d is None else d for d in scales])
    rs = np.ones(b) if root_scale is None else np.asarray(root_scale, np.float64)
    datas = [s.data for s in sims]
    force, torque = np.zeros((b, ctrl.substeps)), np.zeros((b, ctrl.substeps))
    acc = np.zeros((b, len(first._geoms), 3))
    for k in range(ctrl.substeps):
        tau = batch_torques(ctrl, np.stack([d.qpos for d in datas]), np.stack([d.qvel for d in datas]), tqs[k],
                            tv, rs, dof)
        for s, t in zip(sims, tau):
            s.substep(k, t)
        acc += c_geom_contact_forces_batch(model, datas)[:, first._geoms]
        force[:, k], torque[:, k] = first._measure.ratios_batch(model, datas, tau)
    return np.stack([s.end_frame(force[j], torque[j], acc[j]) for j, s in enumerate(sims)])


def check_states(sims, saved, imps: np.ndarray, config: FaultConfig | None = FaultConfig()
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``CSim.check_state`` of b engines after a frame from ``saved`` (their ``save_state``): (impulses (b, C,
    3) with the bad ones zeroed, bad (b,)); the bad engines are restored. ``config`` None: bad = a non-finite
    state, nothing restored (``saved`` unused)."""
    q, v = np.stack([s.data.qpos for s in sims]), np.stack([s.data.qvel for s in sims])
    finite = np.isfinite(q).all(1) & np.isfinite(v).all(1)
    if config is None:
        return imps, ~finite
    warned = np.array([s._instability_warnings() > w for s, (_, w) in zip(sims, saved)])
    bad = (warned | ~finite                                       # MuJoCo reset the data itself
           | (np.abs(v).max(1) > config.max_qvel) | (np.abs(q[:, :3]).max(1) > config.max_height))
    for j in np.flatnonzero(bad):
        sims[j].restore(saved[j][0])
        imps[j] = 0.0
    return imps, bad


def guarded_frame(sims, target_qpos: np.ndarray, pushes=None, pull=None, root_scale: np.ndarray | None = None,
                  track_velocity: str | None = None, config: FaultConfig | None = FaultConfig()
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``step_frame`` behind the fault check of ``check_states``: (impulses (b, C, 3), failed (b,))."""
    saved = None if config is None else [s.save_state() for s in sims]
    imps = step_frame(sims, target_qpos, pushes, pull, root_scale, track_velocity)
    return check_states(sims, saved, imps, config)


def rollout_passive(model: mujoco.MjModel, qpos0: np.ndarray, nsteps: int, nthread: int = 2) -> np.ndarray:
    """Passive (uncontrolled) states of B characters for ``nsteps`` from qpos0 (B, nq) with
    ``mujoco.rollout`` on ``nthread`` threads: a throughput reference. Returns (B, nsteps, nstate)."""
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

"""The sampling MPC behind the simulator boundary, one frame at a time: ``MPCRunner`` duck-types
``runner.CRunner`` for one character whose future targets are known a horizon ahead (issue 19).

Each step plans with ``sim.mpc.SamplingMPC`` on the horizon's reference (``future``: the next ``horizon`` target
qpos, set by the caller before the step; or, for the closed-loop research arms, the current target held or
extrapolated) and steps the MPC's plant (the package PD with its kp as joint stiffness); the root's 6 dofs get
exactly 0, so no external wrench acts on the character (``wrench.RootWrench`` reads 0). A user's push or pull
reaches the character's steps, never the rollouts, and counts on the collider of the body it acts on, as in
``CSim``. The wrapped ``CRunner``'s ``CSim`` is kept equal to the MPC's state for the caller's readers.

Users: the closed loop (``realtime_mpc.BufferedLoop``, ``pomp demo``'s default) through ``step`` (target poses), and
the perturbed episodes (``perturb_replay.run_episode`` with the MPC) through ``step_qpos`` (target qpos, ``CRunner``'s
contract). Measured in docs/physics.md.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from pomp_jax.sim.character import C2M
from pomp_jax.sim.contacts import c_geom_contact_forces
from pomp_jax.sim.mpc import MPCConfig, SamplingMPC, references
from pomp_jax.sim.perturb import xfrc_np
from pomp_jax.sim.pose import poses_to_qpos_np
from pomp_jax.sim.runner import CState, SimOutput, _take
from pomp_jax.sim.wrench import RootWrench, Wrench, user_force_active_np


class MPCRunner:
    """Duck-types ``CRunner`` (``reset``, ``step``, ``characters``, ``close``) for ONE character: each ``step``
    builds the horizon's reference from the target (module doc), plans with ``SamplingMPC`` and steps the MPC's
    plant; the wrapped runner's ``CSim`` is kept in the simulated state."""

    def __init__(self, runner, kp: np.ndarray, config: MPCConfig, reference: str, fail_distance: float,
                 reanchor: bool = False, relative: bool = False, fail_core: bool = False):
        self.reanchor = bool(reanchor)
        if runner.characters != 1:
            raise ValueError("MPCRunner: one character")
        self.inner, self.csim = runner, runner._sims[0]
        self.reference, self.cfg = reference, config
        m0 = self.csim.model
        self.K = self.csim.controller.substeps
        self.dt = self.csim.controller.frame_dt
        self.ids = np.array([b for b in range(1, m0.nbody) if m0.body_rootid[b] == 1])   # the character's bodies
        H, K = config.horizon, self.K
        names = [mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_BODY, int(b)) or "" for b in self.ids]
        core = np.array([not any(k in n for k in ("Leg", "Foot", "Toes", "Arm", "Hand", "Shoulder")) for n in names])
        fail_mask = core if fail_core else None
        tq = np.tile(m0.qpos0, (H, 1))
        self.mpc = SamplingMPC(m0, np.asarray(kp, np.float64), np.tile(m0.qpos0, (H, K, 1)),
                               np.zeros((H, K, m0.nv)), tq, np.zeros((H, len(self.ids), 3)), self.ids,
                               fail_distance, config, relative=relative, fail_mask=fail_mask)
        self.m = self.mpc.model
        self.data = mujoco.MjData(self.m)
        self._kin = mujoco.MjData(self.m)
        self.measure = RootWrench.of(self.m)
        self.geoms = np.asarray(self.csim._geoms)
        self.prev: np.ndarray | None = None
        self.prev_before: np.ndarray | None = None
        self.future: np.ndarray | None = None          # (H, nq) the next targets, row 0 this frame's (set by the caller)
        self.plan_s: list[float] = []
        self.log: list[dict] = []
        self.lift: list[float] = []                    # m: the set-point lift of each frame's target (MuJoCo z)

    @property
    def characters(self) -> int:
        return 1

    def close(self) -> None:
        self.inner.close()

    def _sync_in(self) -> None:
        d = self.csim.data
        mujoco.mj_resetData(self.m, self.data)
        self.data.qpos[:], self.data.qvel[:] = d.qpos, d.qvel
        mujoco.mj_forward(self.m, self.data)

    def reset(self, poses, qvel=None) -> CState:
        st = self.inner.reset(poses, qvel)
        self._sync_in()
        self.prev = self.prev_before = None
        self.mpc.reset()
        return st

    def horizon(self, tq: np.ndarray, tqs, v: np.ndarray):
        """(sp (H, K, nq), vref (H, K, nv), tq (H, nq), ref_body (H, B, 3)) from the frame's lifted target
        ``tq``, its substep set points ``tqs`` (K, nq) and velocity ``v`` (nv,)."""
        m, H, K, dt = self.m, self.cfg.horizon, self.K, self.dt
        if self.reference in ("lookahead", "buffer", "predicted"):  # the predicted / committed targets, lifted
            seq = np.stack([self.prev_before if self.prev_before is not None else tq, tq]
                           + [self.csim._lift(q.copy()) for q in self.future[1:H]])
            sp, vref, _ = references(m, seq, 1.0 / dt, K)
            sp, vref, tqh = sp[1:], vref[1:], seq[1:]
            sp[0] = np.asarray(tqs)
            return sp, vref, tqh, self._bodies(tqh)
        ve = v.copy()
        if self.reference == "hold":
            ve[:] = 0.0
        elif self.reference == "root":
            ve[2] = 0.0
            ve[6:] = 0.0
        sp, vref, tqh = np.zeros((H, K, m.nq)), np.zeros((H, K, m.nv)), np.zeros((H, m.nq))
        sp[0], vref[0], tqh[0] = np.asarray(tqs), v, tq
        for h in range(1, H):
            tqh[h] = tq
            mujoco.mj_integratePos(m, tqh[h], ve, h * dt)
            for s in range(K):
                sp[h, s] = tq
                mujoco.mj_integratePos(m, sp[h, s], ve, (h - 1 + (s + 1) / K) * dt)
            vref[h] = ve
        return sp, vref, tqh, self._bodies(tqh)

    def _reanchored(self, sp, vref, tqh, ref_body):
        """The horizon's reference moved horizontally so that its first frame's root is over the character's
        root (MuJoCo x, y; canonical z, x): the cost and the failure rule then score the motion relative to where
        the character is, and a fall (vertical) still fails. The joints' set points are rotations: unchanged; at
        root bound 0 the root's set point acts on nothing but the cost."""
        delta = self.data.qpos[0:2] - tqh[0, 0:2]
        sp, tqh, ref_body = sp.copy(), tqh.copy(), ref_body.copy()
        sp[..., 0:2] += delta
        tqh[:, 0:2] += delta
        ref_body[..., 2] += delta[0]
        ref_body[..., 0] += delta[1]
        return sp, vref, tqh, ref_body

    def _bodies(self, tqh: np.ndarray) -> np.ndarray:
        """(H, B, 3) canonical world positions of the tracked bodies in the poses ``tqh`` (H, nq)."""
        ref = np.zeros((len(tqh), len(self.ids), 3))
        for h, q in enumerate(tqh):
            self._kin.qpos[:] = q
            mujoco.mj_kinematics(self.m, self._kin)
            ref[h] = self._kin.xpos[self.ids] @ C2M
        return ref

    def reset_qpos(self, qpos: np.ndarray, qvel: np.ndarray | None = None,
                   prev_targets: np.ndarray | None = None) -> CState:
        """``CRunner.reset_qpos`` for the one character (qpos (1, nq)); the nominal is forgotten."""
        st = self.inner.reset_qpos(qpos, qvel, prev_targets)
        self._sync_in()
        self.prev = None if prev_targets is None else self.csim._lift(np.array(prev_targets[0], np.float64))
        self.prev_before = None
        self.mpc.reset()
        return st

    def step(self, state: CState, targets, pushes=None, pull=None, root_scale=None):
        """One frame toward the target pose ``targets`` (batched over the one character): plan from the
        character's state, step it (module doc; a bad frame as ``step_qpos``). ``root_scale`` is ignored: the root
        gets no assist."""
        tq = poses_to_qpos_np(self.csim.pm, np.asarray(targets.root_pos, np.float64),
                              np.asarray(targets.rotations, np.float64))[0]
        imp, failed = self._guarded_frame(tq, _take(pushes, 0), _take(pull, 0))
        w = self.csim.wrench
        return state, SimOutput(state.poses(), imp[None], np.array([failed]),
                                Wrench(*(np.asarray(a)[None] for a in w)))

    def step_qpos(self, state: CState, target_qpos: np.ndarray, pushes=None, pull=None, root_scale=None,
                  track_velocity: str | None = None) -> tuple[CState, np.ndarray, np.ndarray]:
        """``CRunner.step_qpos`` for the one character: toward target qpos (1, nq), the horizon from ``future``;
        returns (state, impulses (1, C, 3), failed (1,)). ``root_scale`` and ``track_velocity`` are ignored (no
        root assist; the set points are the MPC's)."""
        imp, failed = self._guarded_frame(np.asarray(target_qpos, np.float64)[0], _take(pushes, 0), _take(pull, 0))
        return state, imp[None], np.array([failed])

    def _guarded_frame(self, target_qpos: np.ndarray, user_push, user_pull) -> tuple[np.ndarray, bool]:
        """``_frame`` with the fallbacks of bad input, flagged (``failed`` True), never a NaN in the state: a
        non-finite target is replaced by the last one (the character's own pose before any), non-finite rows of
        ``future`` by this frame's target; a frame that leaves the state non-finite is undone (the character put
        back where it was, at rest, the nominal forgotten, its impulses 0). Returns (impulses (C, 3), failed)."""
        d = self.data
        bad = not np.isfinite(target_qpos).all()
        if bad:
            target_qpos = (self.prev if self.prev is not None else d.qpos).copy()
        if self.future is not None:
            rows = ~np.isfinite(self.future).all(axis=1)
            if rows.any():
                self.future = np.where(rows[:, None], target_qpos[None], self.future)
        qpos0 = d.qpos.copy()
        imp, ok = self._frame(target_qpos, user_push, user_pull)
        if not ok:
            mujoco.mj_resetData(self.m, d)
            d.qpos[:] = qpos0
            mujoco.mj_forward(self.m, d)
            self.mpc.reset()
            self._sync_out()
            imp = np.zeros_like(imp)
        return imp, bad or not ok

    def _frame(self, target_qpos: np.ndarray, user_push, user_pull) -> tuple[np.ndarray, bool]:
        """One frame toward ``target_qpos`` (nq,): the set points (lifted as the PD's), the horizon's reference,
        the plan, K substeps of the plant with the user's push / pull on the character only; the frame's external
        wrench on the root is left in the ``CSim``'s ``wrench``. Returns (impulses (C, 3) canonical N s, the state
        is finite)."""
        cs, m, d, K = self.csim, self.m, self.data, self.K
        user = user_push is not None or user_pull is not None
        pushing = user and user_force_active_np(cs.frame, user_push, user_pull)
        ext_sum = np.zeros((m.nbody, 3))
        raw_z = float(target_qpos[2])
        tq, tqs, _ = cs.controller.set_points_np(target_qpos, self.prev, cs._lift, "none")
        self.lift.append(float(tq[2]) - raw_z)
        v = np.zeros(m.nv)
        if self.prev is not None:
            mujoco.mj_differentiatePos(m, v, self.dt, self.prev, tq)
        self.prev_before, self.prev = self.prev, tq.copy()
        ref = self.horizon(tq, tqs, v)
        if self.reanchor:
            ref = self._reanchored(*ref)
        self.mpc.set_reference(*ref)
        t0 = time.perf_counter()
        plan = self.mpc.plan(d, 0)
        self.plan_s.append(time.perf_counter() - t0)
        self.log.append(dict(self.mpc.last))
        force, torque = np.zeros(K), np.zeros(K)
        acc = np.zeros((len(self.geoms), 3))
        for s in range(K):
            self.mpc.apply(d, 0, s, plan[0, s])
            if user:
                d.xfrc_applied[:] = xfrc_np(m.nbody, cs.frame, d.xpos, user_push, user_pull)
                ext_sum += d.xfrc_applied[:, 0:3]
            mujoco.mj_step(m, d)
            force[s], torque[s] = self.measure.ratios_np(m, d)
            if d.ncon:
                acc += c_geom_contact_forces(m, d)[self.geoms]
        d.xfrc_applied[:] = 0.0
        ok = bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())
        self._sync_out()
        cs.frame += 1
        cs.prev_target = tq
        cs.wrench = Wrench(force, torque, np.full(K, pushing))
        acc = acc + cs._onto @ ext_sum                  # a push counts on the collider of its body (as CSim)
        return (acc * m.opt.timestep) @ C2M, ok

    def _sync_out(self) -> None:
        """The caller's ``CSim`` set to the MPC's state (its readers: poses, positions, heights)."""
        c = self.csim.data
        c.qpos[:], c.qvel[:] = self.data.qpos, self.data.qvel
        mujoco.mj_forward(self.csim.model, c)


__all__ = ["MPCRunner"]

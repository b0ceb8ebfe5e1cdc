"""Predictive-sampling MPC over the PD's set points: tracking with joint torques and contacts only (issue 19).

The replay's controller when ``SimulateConfig.controller == "mpc"`` (``replayer.ClipReplayer.track_mpc``), and the
one implementation that issue 19's study runs too (``experiments/controller_study.py: run_mpc``, its ablation
assist through ``SamplingMPC``'s ``assist``): predictive sampling (Howell et al. 2022, the planner of MuJoCo MPC;
the online form of SAMCON, Liu et al. 2010). C MuJoCo, float64 NumPy, seeded
``np.random.Generator``. Units: SI (m, rad, s, N, N m); the PD's gains kp (1/s^2 x the dof's inertia scale, as the
package's ``pd.model_gains``) and kd as the package's.

0. The plant. The package PD per ball joint, tau = kp log(q^-1 q*) + kd v* - kd qdot (``controller.Controller``'s
   law; q* the substep's set point, v* its velocity), with the kp term as MuJoCo's joint stiffness
   (``spring_model``: a model copy with ``jnt_stiffness`` = kp toward ``qpos_spring`` = q*; MuJoCo's passive
   -kp log(q*^-1 q) is the same torque), kd in ``dof_damping`` (implicit, as the package's PD) and
   kd v* + kp u in ``qfrc_applied``. u (D,) on the chosen dofs (``MPCConfig.dofs``: spine, chest, legs, feet
   and toes, D = 30 on Bandai-2's skeleton; or every ball joint) moves the set point by u in its tangent space, to
   first order. The root's 6 dofs get exactly 0: no external wrench (``wrench.RootWrench`` reads 0), unless the
   replay asks for the package's residual root force (``root_bound`` > 0: the PD's bounded root rows,
   ``pd_batch.batch_torques``, in the rollouts and the character's steps alike; or the study's ``assist``, a
   root wrench per ``MjData``, likewise). Rollouts and the character
   run this same model, so a rollout from a copy of the character's ``MjData`` (``mj_copyData``) is what the
   character will do when given that offset.
1. The set points (``references``): frame i's substep s (s = 0..K-1, w = (s + 1) / K) holds
   q*_{i,s} = tq[i-1] (+) w dt v_f[i] (``mj_integratePos``; v_f the forward difference of the targets), the
   package's interpolated set point, with v*_{i,s} = (1 - w) v_c[i-1] + w v_c[i] (v_c the central velocity).
2. u(t): a linear spline through ``knots`` knots evenly over the horizon (H frames, H K substeps).
3. Each update (every ``every`` frames), N = ``samples`` candidates: U_0 = the previous best shifted by
   ``every`` frames (its last knot held), U_1 = 0 (the plain PD), U_n = U_0 + sigma eps_n (eps_n ~ N(0, I) per
   knot and dof), each clipped to |u| <= ``limit`` (rad); each rolled out H frames from the character's state.
4. Cost, what it optimises: J_n = sum over the horizon's frames f of
   w_body mean_b |x_b - x^_b|^2 + w_root |p - p^|^2 + w_vel |p' - p'^|^2 + w_up sum_{pelvis, chest} |z - z^|^2
   + w_com |c_xy - c^_xy|^2 + w_fail [failed by f], plus w_effort H mean(U_n^2)
   (x_b: the tracked bodies' positions against the mocap, m, in the failure rule's frame; p, p': the root position
   (m) and linear velocity (m/s) against the target's; z: the body's world z axis against the target pose's; c:
   the centre of mass (m) against the target pose's; failed: a tracked body beyond ``fail_distance`` at some
   frame up to f).
5. The best candidate (``temperature`` > 0: the MPPI mean with weights exp(-(J_n - J_min) / (T mean(J - J_min))))
   becomes the next nominal; its first ``every`` frames are applied to the character.

Cost: N x H x K ``mj_step`` per update (32 x 24 x 4 = 3,072 with the defaults, about 0.1 s on one core here).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.sim.character import C2M
from pomp_jax.sim.contacts import c_geom_contact_forces
from pomp_jax.sim.pd import PDConfig
from pomp_jax.sim.sampling import HorizonRef, Rollouts, candidates, score, select, shift_knots, spline
from pomp_jax.sim.wrench import RootWrench, Wrench

TORSO_LEGS = ("Spine", "Chest", "UpperLeg", "LowerLeg", "Foot", "Toes")   # joint-name parts of "legs_torso"


@dataclass(frozen=True)
class MPCConfig:
    """The sampling MPC's parameters (module doc); the defaults are the research controller's (issue 19)."""

    samples: int = 32              # N candidate offset trajectories per update (0: the shifted best, 1: the PD)
    horizon: int = 24              # frames (0.4 s at 60 fps)
    knots: int = 3                 # linear-spline knots over the horizon
    every: int = 1                 # frames between updates (the best's first ``every`` frames are applied)
    sigma: float = 0.02            # rad: Gaussian noise on each knot's set-point offset
    dofs: str = "legs_torso"       # "legs_torso" (spine, chest, legs, feet, toes) or "all" ball-joint dofs
    limit: float = 0.2             # rad: |offset| clip per dof
    w_body: float = 30.0           # mean squared tracked-body error (m^2)
    w_root: float = 10.0           # squared root position error (m^2)
    w_up: float = 1.0              # squared pelvis and chest z-axis error
    w_vel: float = 0.1             # squared root linear velocity error ((m/s)^2)
    w_com: float = 10.0            # squared horizontal centre-of-mass error (m^2)
    w_fail: float = 100.0          # per frame with a body beyond the failure distance
    w_effort: float = 0.0          # squared offset (rad^2, mean over dofs and knots)
    temperature: float = 0.0       # 0: take the best; > 0: MPPI mean
    seed: int = 0
    leg_kp: float = 2400.0         # N m/rad: the plant's kp of the PD's "leg" group (0: the PD's own)
    foot_kp: float = 1600.0        # N m/rad: the plant's kp of the PD's "foot" group (0: the PD's own)
    torso_kp: float = 9600.0       # N m/rad: the plant's kp of the PD's "torso" group (0: the PD's own)

    def __post_init__(self):
        if self.samples < 2:
            raise PompInputError(f"mpc.samples must be >= 2 (the shifted best and the PD), got {self.samples}",
                                 field="mpc.samples")
        if self.horizon < 1 or self.knots < 1 or self.every < 1:
            raise PompInputError("mpc.horizon, mpc.knots and mpc.every must be >= 1", field="mpc")
        if not 1 <= self.every <= self.horizon:
            raise PompInputError(f"mpc.every must be in 1..horizon, got {self.every}", field="mpc.every")
        if not all(k >= 0 for k in (self.leg_kp, self.foot_kp, self.torso_kp)):
            raise PompInputError("mpc.leg_kp, mpc.foot_kp and mpc.torso_kp must be >= 0 (0: the PD's own gain)",
                                 field="mpc")
        if self.dofs not in ("legs_torso", "all"):
            raise PompInputError(f"mpc.dofs must be 'legs_torso' or 'all', got {self.dofs!r}", field="mpc.dofs")


def plant_pd(pd: PDConfig, config: MPCConfig) -> PDConfig:
    """The PD the MPC's plant runs: ``pd`` with its "leg", "foot" and "torso" groups' kp replaced by
    ``config.leg_kp``, ``foot_kp`` and ``torso_kp`` (0 keeps the PD's; kd follows kp through ``damping_ratio``).
    A compliant body is what lets the sampler hold runs at zero external wrench: with the PD's calibrated gains
    (leg 19,200, foot 12,800, torso 38,400 N m/rad, calibrated for the assisted PD) the runs drift and reset
    (docs/physics.md, "Compliant plant")."""
    over = {"leg": config.leg_kp, "foot": config.foot_kp, "torso": config.torso_kp}
    return replace(pd, gains=tuple((g, over[g] if over.get(g, 0.0) > 0 else kp, kd) for g, kp, kd in pd.gains))


def spring_model(model: mujoco.MjModel, kp: np.ndarray) -> mujoco.MjModel:
    """A copy of ``model`` whose ball joints carry the PD's kp (nv,) as joint stiffness toward ``qpos_spring``:
    MuJoCo's passive -kp log(q_spring^-1 q) is the PD's kp log(q^-1 q*) with q* = ``qpos_spring``. The free
    joint gets none (its passive force stays 0)."""
    m = copy.deepcopy(model)
    for j in range(1, m.njnt):
        m.jnt_stiffness[j] = float(kp[m.jnt_dofadr[j]])
    m.jnt_stiffness[0] = 0.0
    return m


def references(model: mujoco.MjModel, tq: np.ndarray, fps: float, substeps: int):
    """(sp (F, K, nq), vref (F, K, nv), vc (F, nv)): the substeps' set points and velocities (module doc, 1) and
    the targets' central velocities; row 0 of sp holds tq[0] (frame 0 is not stepped)."""
    F, dt, K = len(tq), 1.0 / fps, int(substeps)
    vf = np.zeros((F, model.nv))
    for i in range(1, F):
        mujoco.mj_differentiatePos(model, vf[i], dt, tq[i - 1], tq[i])
    if F > 1:
        vf[0] = vf[1]
    vc = vf.copy()
    vc[:-1] = 0.5 * (vf[:-1] + vf[1:])
    sp, vref = np.zeros((F, K, model.nq)), np.zeros((F, K, model.nv))
    sp[0] = tq[0]
    for i in range(1, F):
        for s in range(K):
            w = (s + 1) / K
            sp[i, s] = tq[i - 1]
            mujoco.mj_integratePos(model, sp[i, s], vf[i], w * dt)
            vref[i, s] = (1 - w) * vc[i - 1] + w * vc[i]
    return sp, vref, vc


def offset_dofs(model: mujoco.MjModel, which: str) -> np.ndarray:
    """The dofs u acts on: every ball joint's (``all``) or those whose joint name has a ``TORSO_LEGS`` part."""
    dofs = []
    for j in range(1, model.njnt):
        nm = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or ""
        if which == "all" or any(x in nm for x in TORSO_LEGS):
            dofs += list(range(model.jnt_dofadr[j], model.jnt_dofadr[j] + 3))
    if not dofs:
        raise PompInputError(f"mpc.dofs={which!r} selects no joint of this model", field="mpc.dofs")
    return np.array(dofs)


def reference_arrays(model: mujoco.MjModel, vref: np.ndarray, tq: np.ndarray, up_bodies: np.ndarray):
    """(ff (F, K, nv) the set-point velocity torque kd v* (MuJoCo's ``dof_damping`` of ``model`` times ``vref``; the
    -kd qdot is the model's damping; 0 on the root), com (F, 3) the targets' centre of mass, up (F, U, 3) the world
    z axis of ``up_bodies`` at the targets ``tq`` (F, nq)); MuJoCo world frame."""
    ff = np.zeros_like(vref)
    ff[..., 6:] = model.dof_damping[6:] * vref[..., 6:]
    d = mujoco.MjData(model)
    F = len(tq)
    com, up = np.zeros((F, 3)), np.zeros((F, len(up_bodies), 3))
    for i in range(F):
        d.qpos[:] = tq[i]
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        com[i], up[i] = d.subtree_com[1], d.xmat[up_bodies].reshape(-1, 3, 3)[:, :, 2]
    return ff, com, up


def upright_bodies(model: mujoco.MjModel) -> np.ndarray:
    """(U,) the bodies whose z axis the cost holds up: the pelvis (body 1) and the first body named Chest."""
    chest = [b for b in range(model.nbody) if "Chest" in (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "")]
    return np.array([1] + chest[:1])


class SamplingMPC:
    """The planner (module doc) for one clip. ``model``: the clip model with the PD's kd as ``dof_damping``;
    ``kp`` (nv,) the PD's gains; ``sp`` (F, K, nq), ``vref`` (F, K, nv) from ``references``; ``tq`` (F, nq) the
    frame targets; ``ref_body`` (F, B, 3) the mocap's tracked-body positions (canonical world, ``C2M`` from
    MuJoCo's); ``body_ids`` (B,) those bodies; ``root`` optional (qpos (b, nq), qvel (b, nv), q* (nq,), v* (nv,))
    -> (b, 6) root force of the package's residual (None or a zero bound: none); ``assist`` optional, instead
    of ``root``, (model, data, q* (nq,), v* (nv,)) -> (6,) a root wrench per ``MjData`` (the study's ablation
    assist, ``experiments/research_controllers.py: assist_wrench``; None: none), written into
    ``qfrc_applied[0:6]`` in the rollouts and the character's steps alike. ``self.model`` is the spring model
    that the rollouts and the character both run on. ``set_reference`` swaps the reference arrays for a
    closed loop that knows its reference a horizon at a time (``experiments/closed_loop_mpc.py``). ``relative``:
    the body term and the failure rule on positions about each one's root, horizontally (the rollout's root
    ``qpos[0:2]``, the reference's ``tq[:, 0:2]``; the closed-loop experiment); ``fail_mask`` (B,) bool: the
    tracked bodies the failure rule reads (default all). ``last`` after a plan: the best candidate's cost, the
    PD's and the nominal's, how many candidates failed, and the best one's first failing horizon frame (-1: none)
    and body id (None); ``predicted`` the ``MjData`` of the best candidate's rollout at the horizon's end (the
    character's state H frames ahead if the plan were kept: valid until the next ``plan``)."""

    def __init__(self, model: mujoco.MjModel, kp: np.ndarray, sp: np.ndarray, vref: np.ndarray, tq: np.ndarray,
                 ref_body: np.ndarray, body_ids, fail_distance: float, config: MPCConfig = MPCConfig(),
                 root=None, assist=None, relative: bool = False, fail_mask: np.ndarray | None = None):
        if root is not None and assist is not None:
            raise PompInputError("SamplingMPC: give root or assist, not both", field="mpc")
        self.cfg, self.model, self.assist, self.relative = config, spring_model(model, kp), assist, bool(relative)
        m = self.model
        self.ids, self.fail, self.root = np.asarray(body_ids), float(fail_distance), root
        self.fail_mask = np.ones(len(self.ids), bool) if fail_mask is None else np.asarray(fail_mask, bool)
        self.dofs = offset_dofs(m, config.dofs)
        self.kpd = np.asarray(kp, np.float64)[self.dofs]
        self.up_bodies = upright_bodies(m)
        self.set_reference(sp, vref, tq, ref_body)
        self.pool = [mujoco.MjData(m) for _ in range(config.samples)]
        self.rng = np.random.default_rng(config.seed)
        self.best = np.zeros((config.knots, len(self.dofs)))
        self.last: dict = {}
        self.predicted: mujoco.MjData | None = None

    def set_reference(self, sp: np.ndarray, vref: np.ndarray, tq: np.ndarray, ref_body: np.ndarray) -> None:
        """Replace the reference that ``plan`` and ``apply`` read: ``sp`` (F, K, nq), ``vref`` (F, K, nv), ``tq``
        (F, nq), ``ref_body`` (F, B, 3) as in the constructor (which calls this once with the clip's). A closed
        loop, whose reference is known one frame at a time, sets a horizon's worth (F = horizon, row 0 the frame
        about to be stepped) before each ``plan(data, 0)``; the nominal is kept."""
        self.sp, self.vref, self.tq, self.ref_body = sp, vref, tq, ref_body
        self.K = sp.shape[1]
        self.ff, self.ref_com, self.ref_up = reference_arrays(self.model, vref, tq, self.up_bodies)

    def reset(self) -> None:
        """Forget the nominal (after the character was reset)."""
        self.best[:] = 0.0

    def _root(self, datas, i: int, s: int) -> np.ndarray | None:
        if self.root is None:
            return None
        return self.root(np.stack([d.qpos for d in datas]), np.stack([d.qvel for d in datas]), self.sp[i, s],
                         self.vref[i, s])

    def apply(self, data: mujoco.MjData, i: int, s: int, offset: np.ndarray) -> None:
        """Set up substep s of frame i on ``data`` and the model: set point, kd v*, kp offset (and the root
        residual or the assist when asked for)."""
        self.model.qpos_spring[:] = self.sp[i, s]
        data.qfrc_applied[:] = self.ff[i, s]
        data.qfrc_applied[self.dofs] += self.kpd * offset
        r = self._root((data,), i, s)
        if r is not None:
            data.qfrc_applied[0:6] = r[0]
        if self.assist is not None:
            data.qfrc_applied[0:6] = self.assist(self.model, data, self.sp[i, s], self.vref[i, s])

    def horizon_reference(self, i: int, H: int) -> HorizonRef:
        """The reference of frames i .. i + H - 1 for ``sampling.score`` (MuJoCo world frame)."""
        f = slice(i, i + H)
        return HorizonRef(self.ref_body[f] @ C2M.T, self.tq[f, 0:3], self.vref[f, -1, 0:3], self.ref_up[f],
                          self.ref_com[f], np.ones(H, bool))

    def rollouts(self, data: mujoco.MjData, U: np.ndarray, i: int, H: int) -> Rollouts:
        """C MuJoCo rollouts of the per-substep offsets ``U`` (N, >= H K, D) for frames i .. i + H - 1 from the
        character's state ``data``, each on its own pool ``MjData`` (left at the horizon's end)."""
        m, K = self.model, self.K
        N = len(U)
        for d in self.pool:
            mujoco.mj_copyData(d, m, data)
        B, nu = len(self.ids), len(self.up_bodies)
        roll = Rollouts(np.zeros((N, H, B, 3)), np.zeros((N, H, 3)), np.zeros((N, H, 3)), np.zeros((N, H, nu, 3)),
                        np.zeros((N, H, 3)))
        for h in range(H):
            f = i + h
            for s in range(K):
                m.qpos_spring[:] = self.sp[f, s]
                ff = self.ff[f, s]
                u = U[:, h * K + s] * self.kpd
                r = self._root(self.pool, f, s)
                for n, d in enumerate(self.pool):
                    d.qfrc_applied[:] = ff
                    d.qfrc_applied[self.dofs] += u[n]
                    if r is not None:
                        d.qfrc_applied[0:6] = r[n]
                    if self.assist is not None:
                        d.qfrc_applied[0:6] = self.assist(m, d, self.sp[f, s], self.vref[f, s])
                    mujoco.mj_step(m, d)
            for n, d in enumerate(self.pool):
                roll.body[n, h] = d.xpos[self.ids]
                roll.root_pos[n, h], roll.root_vel[n, h] = d.qpos[0:3], d.qvel[0:3]
                roll.up[n, h] = d.xmat[self.up_bodies].reshape(-1, 3, 3)[:, :, 2]
                roll.com[n, h] = d.subtree_com[1]
        return roll

    def plan(self, data: mujoco.MjData, i: int) -> np.ndarray:
        """Offsets (every, K, D) for frames i .. i + every - 1 from the character's state ``data`` (before frame
        i's first substep); ``self.last``: the update's costs. The rollouts are C MuJoCo's; candidates, spline,
        cost and selection are ``sim.sampling``'s (with NumPy)."""
        p, K = self.cfg, self.K
        F = len(self.tq)
        H = min(p.horizon, F - i)
        L = H * K
        shifted = shift_knots(np, self.best, p.horizon * K, p.every * K)
        N = p.samples
        cand = candidates(np, shifted, self.rng.standard_normal((N - 2,) + shifted.shape), p.sigma, p.limit)
        U = spline(np, cand, p.horizon * K)[:, :L]
        roll = self.rollouts(data, U, i, H)
        with np.errstate(invalid="ignore", over="ignore"):
            sc = score(np, roll, self.horizon_reference(i, H), cand, p, self.fail, self.fail_mask, self.relative)
            self.best, k = select(np, sc.cost, cand, p.temperature)
        k = int(k)
        best_u = spline(np, self.best[None], p.horizon * K)[0, :p.every * K]
        self.predicted = self.pool[k]           # the best rollout's state at the horizon's end
        self.last = {"cost": float(sc.cost[k]), "cost_pd": float(sc.cost[1]), "cost_nominal": float(sc.cost[0]),
                     "best": k, "failed": int(sc.failed.sum()), "best_first_failed_frame": int(sc.first_fail[k]),
                     "best_failed_body": int(self.ids[sc.fail_body[k]]) if sc.fail_body[k] >= 0 else None}
        return best_u.reshape(p.every, K, -1)


def hold_finite(target_qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(targets (F, nq) with every non-finite frame replaced by the last finite one before it (the first finite
    one for leading frames), bad (F,) bool: the replaced frames). Raises PompInputError when no frame is finite."""
    q = np.asarray(target_qpos, np.float64)
    good = np.isfinite(q).all(axis=1)
    if not good.any():
        raise PompInputError("every target frame is non-finite", field="target_qpos")
    idx = np.maximum.accumulate(np.where(good, np.arange(len(q)), -1))
    idx = np.where(idx < 0, int(np.argmax(good)), idx)
    return q[idx], ~good


def track_mpc(model: mujoco.MjModel, kp: np.ndarray, target_qpos: np.ndarray, ref_world: np.ndarray, body_ids,
              collider_geoms, fps: float, substeps: int, fail_distance: float, config: MPCConfig = MPCConfig(),
              root=None, assist=None):
    """The replay's tracking loop with the MPC (``replayer.ClipReplayer.track``'s contract): frame 0 at the
    target with its central velocity; a frame whose tracked body is beyond ``fail_distance`` (or non-finite) is
    a failure, reset to that frame's target and velocity (the nominal forgotten). ``ref_world`` (F, B, 3): the
    mocap positions of ``body_ids`` (canonical world). ``root`` / ``assist``: the package's residual root law or
    a per-``MjData`` root wrench (``SamplingMPC``), None for none. Returns (qpos (F, nq), world impulses
    (F, C, 3) canonical N s, failed (F,) bool, the external wrench on the root of frames 1..F-1 (``Wrench``,
    (F - 1, K) fields), the MPC's seconds of planning). A non-finite target frame is replaced by the last finite one
    (``hold_finite``) and flagged failed: the clip goes on, no NaN reaches the outputs."""
    F, K = target_qpos.shape[0], int(substeps)
    target_qpos, bad_target = hold_finite(target_qpos)
    sp, vref, vc = references(model, target_qpos, fps, K)
    ctl = SamplingMPC(model, kp, sp, vref, target_qpos, ref_world, body_ids, fail_distance, config, root, assist)
    m = ctl.model
    data = mujoco.MjData(m)
    measure = RootWrench.of(m)
    geoms = np.asarray(collider_geoms)
    ids = np.asarray(body_ids)

    def reset(i: int) -> None:
        mujoco.mj_resetData(m, data)
        data.qpos[:], data.qvel[:] = target_qpos[i], vc[i]
        mujoco.mj_forward(m, data)
        ctl.reset()

    qpos, failed = np.zeros((F, m.nq)), np.zeros(F, bool)
    imp = np.zeros((F, len(geoms), 3))
    force, torque = np.zeros((max(F - 1, 0), K)), np.zeros((max(F - 1, 0), K))
    reset(0)
    qpos[0] = data.qpos
    plan, at, plan_s = None, 0, 0.0
    for i in range(1, F):
        if plan is None or at >= len(plan):
            t0 = time.perf_counter()
            plan, at = ctl.plan(data, i), 0
            plan_s += time.perf_counter() - t0
        acc = np.zeros((len(geoms), 3))
        for s in range(K):
            ctl.apply(data, i, s, plan[at, s])
            mujoco.mj_step(m, data)
            force[i - 1, s], torque[i - 1, s] = measure.ratios_np(m, data)
            if data.ncon:
                acc += c_geom_contact_forces(m, data)[geoms]
        at += 1
        imp[i] = (acc * m.opt.timestep) @ C2M
        ok = np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
        dist = np.linalg.norm(data.xpos[ids] @ C2M - ref_world[i], axis=-1) if ok else np.inf
        if not np.all(dist <= fail_distance):
            failed[i] = True
            reset(i)
            plan = None
            imp[i] = 0.0
        qpos[i] = data.qpos
    if F > 1:
        imp[0] = imp[1]
    failed |= bad_target
    return qpos, imp, failed, Wrench(force, torque, np.zeros_like(force, bool)), plan_s


__all__ = [
    "TORSO_LEGS",
    "MPCConfig",
    "SamplingMPC",
    "hold_finite",
    "offset_dofs",
    "plant_pd",
    "reference_arrays",
    "references",
    "spring_model",
    "track_mpc",
    "upright_bodies",
]

"""Three joint-torque-only tracking controllers tried for issue 19, measured by ``controller_study.py``.

They are research code, not the package's controller (``pomp_jax.sim.controller``): at zero external wrench
none meets the replay target (docs/physics.md, "Toward a controller without the root assist"). All run in
C MuJoCo (float64 NumPy) once per physics substep on an ``MjData`` that holds ``mj_forward``'s quantities of the
current state, and return the generalised force (nv,) to write into ``qfrc_applied``: exactly 0 on the free
root's dofs 0..5, unless the ablation assist of ``assist_wrench`` is asked for. For ID-NNLS and MJID the model
handed in must have ``dof_damping`` 0 (the controller computes the whole joint torque); SIMBICON keeps the
package PD's kd in ``dof_damping`` (integrated implicitly by MuJoCo's Euler step, as the package does). MuJoCo's conventions: world z up; the free
joint's dofs 0..2 are the world linear velocity, 3..5 the body-frame angular velocity; a ball joint's 3 dofs are
its child-frame angular velocity; ``mju_subQuat(e, a, b)`` gives e with b exp(e) = a. Units: SI (m, rad, s, N,
N m); gains in acceleration units (1/s^2, 1/s), so a PD term is an acceleration, not a torque.

**ID-NNLS** (``IDNNLS``): inverse dynamics with the root's 6 rows condensed onto contact forces.
1. desired accelerations qdd* (nv,) = a_ref + kp (q_ref [-] q) + kd (v_ref - v), per ball joint, and for the
   root (linear, world; angular, body frame) with its own gains;
2. contact candidates: the bottom corners of the foot collider boxes within ``contact_eps`` of the floor z = 0,
   each with a 4-edge friction pyramid (``mu``), B (nv, 4P) the generalised forces of the unit edges;
3. lambda >= 0 minimising |M_r qdd* + h_r - w_a - B_r lambda|^2 + reg' |lambda|^2 on the root's 6 rows (M_r,
   h_r: rows 0..5 of the mass matrix and bias; w_a the assist, 0 without), an NNLS (``scipy.optimize.nnls``);
4. the root acceleration that wrench realises, qdd_r = M_rr^-1 (B_r lambda + w_a - h_r - M_rj qdd*_j), then
   tau_j = M_jr qdd_r + M_jj qdd*_j + h_j - B_j lambda (clipped to ``torque_limit``); no candidate: lambda = 0
   (floating-base inverse dynamics of the joints alone).

**MJID** (``MJID``): inverse dynamics through MuJoCo's own contact model, linearised on its active set.
With pyramidal cones MuJoCo's forward dynamics minimises 1/2 |qacc - M^-1 (tau - h)|_M^2 + sum_i 1/2 D_i
(J_i qacc - aref_i)^2 over the active constraint rows i, so on a fixed active set
qacc(tau) = qacc0 + H^-1 S^T (tau - tau0), H = M + J_a^T D_a J_a (exact; MuJoCo's efc_J, efc_D, efc_state).
The 45 joint torques minimise the weighted task residual |A qacc(tau) - b|^2 + (w_tau / (m g))^2 |tau - tau0|^2
(closed form, Cholesky), with rows: joints (w_joint) qdd* as above; root orientation (w_ori); the centre of mass
(w_com), m c'' = M[0:3] qacc + h[0:3] - m g e_z with c''* = c''_ref + kp_c (c_ref - c) + kd_c (c'_ref - c');
and each swing foot body (w_swing, 6-D: a_ref + kp_f (x_ref [-] x) + kd_f (v_ref - v), the target lifted by a
``clearance`` while the foot swings; a swing foot touching the floor is never driven down). A stance foot (its
contact label on and its box touching) gets no row: MuJoCo's contacts hold it. A dual NNLS keeps every active
contact row's predicted force >= 0 (J_a qacc(tau) <= aref_a), and the map is re-linearised once when the
active set changed (``n_iter``). No contact force is planned, so none can be mis-delivered.

**SIMBICON** (``Simbicon``): the package's PD with SIMBICON's balance (Yin, Loken, van de Panne 2007) applied to
mocap tracking as in Lee, Kim, Lee 2010, per substep on the set point q* (nq,), v* (nv,):
0. sides k (left, right): a side is in stance when its contact label (foot or toes) is on and one of its foot
   boxes has a corner below ``contact_eps`` (``stance_touch``); s_k = its share of the measured contact normal
   force among the stance sides (equal shares when none is measured);
1. the PD of eq. 1, tau_j = kp_j (q~_j [-] q_j) + kd_j v*_j per ball joint (-kd_j qdot_j is the model's implicit
   damping), kp the package's (x ``gain_scale``), the stance side's ankle and toes x ``foot_gain``;
   q~ = q* except for 2 and 3;
2. (b) swing hip: delta = c_d ((c - p_st) - (c_ref - p_st,ref)) + c_v (c' - c'_ref) + c_w (c - c_ref),
   horizontal (c, c': the centre of mass and its velocity; p_st: the mean stance-foot position; the reference's
   from the set point's kinematics), |delta| <= ``max_angle``; the swing thigh's world target is
   R = exp([delta x e_z]) R_ref (a turn that moves the swing foot along delta), held in the world frame:
   q~_hip = (R_pelvis B_hip)^-1 R (B: the body's fixed frame in its parent; ``swing_world``, else the
   reference's pelvis); ``place`` "ik" moves the swing foot's target by ``leg`` x delta instead (as 3);
3. swing-foot clearance: the swing leg's targets (hip, knee, ankle) moved by one damped least-squares step
   dq = J^T (J J^T + 1e-4 I)^-1 [0, 0, h sigma_k, 0, 0, 0] at the reference pose (J: the foot body's 6-D
   Jacobian over those 9 dofs; sigma_k: the 7-frame mean of 1 - label; h = ``clearance``), the foot's
   orientation kept;
4. (c) virtual model control: tau_leg,k -= k_vmc s_k J_k^T F on each stance leg's dofs, F = m (g e_z
   + kp_c (c_ref - c) + kd_c (c'_ref - c')), J_k the stance foot body's position Jacobian;
5. (a) the pelvis in the world frame: tau_p = kp_p R_pelvis (q*_root [-] q_root) + kd_p (w*_world - w_world);
   each stance hip k replaces its torque by s_k (-tau_p - sum_c R_c (tau_c - kd_c qdot_c)) (world; c: the
   pelvis's other jointed children: the spine and the swing hips), in its own frame, clipped to
   ``torque_limit`` (``cancel_damping``: plus kd qdot, so that the model's damping there cancels).
The root's dofs get exactly 0 (or the ablation assist).

**Sampling MPC**: not here. Its one implementation is the package's, ``pomp_jax.sim.mpc`` (``MPCConfig``,
``SamplingMPC``, ``references``; equations in its docstring), which ``controller_study.py: run_mpc`` runs with this
module's ablation assist (``assist_wrench``) through ``SamplingMPC``'s ``assist`` argument, in its rollouts and
in the character's steps alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import nnls

G = 9.81
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)   # (8, 3)


def box_corners(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """(8, 3) world corners of box geom ``g``."""
    return data.geom_xpos[g] + (_CORNERS * model.geom_size[g]) @ data.geom_xmat[g].reshape(3, 3).T


def ball_pd(model: mujoco.MjModel, q: np.ndarray, v: np.ndarray, q_ref: np.ndarray, v_ref: np.ndarray,
            kp: float, kd: float, out: np.ndarray) -> None:
    """Add kp (q_ref [-] q) + kd (v_ref - v) to ``out`` (nv,) on every ball joint's dofs (joint 0 is the root)."""
    e = np.zeros(3)
    for j in range(1, model.njnt):
        qa, da = model.jnt_qposadr[j], model.jnt_dofadr[j]
        mujoco.mju_subQuat(e, q_ref[qa:qa + 4], q[qa:qa + 4])
        out[da:da + 3] += kp * e + kd * (v_ref[da:da + 3] - v[da:da + 3])


def root_rot_error(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(3,) body-frame rotation from the root's orientation to the reference's (rad)."""
    e = np.zeros(3)
    mujoco.mju_subQuat(e, q_ref[3:7], q[3:7])
    return e


def assist_wrench(data: mujoco.MjData, M: np.ndarray, mass: float, q_ref: np.ndarray, v_ref: np.ndarray,
                  bound: float, kp: float = 400.0, kd: float = 40.0) -> np.ndarray:
    """ABLATION ONLY, an external wrench (6,) on the root: force m (kp (p_ref - p) + kd (v_ref - v)) clipped to
    |F| <= bound m g, torque M_rr,ang (kp log + kd dw) clipped to |tau| <= bound m g x 1 m (0 when bound is 0)."""
    if bound <= 0:
        return np.zeros(6)
    lim = bound * mass * G
    f = mass * (kp * (q_ref[0:3] - data.qpos[0:3]) + kd * (v_ref[0:3] - data.qvel[0:3]))
    t = M[3:6, 3:6] @ (kp * root_rot_error(q_ref, data.qpos) + kd * (v_ref[3:6] - data.qvel[3:6]))
    for x in (f, t):
        n = np.linalg.norm(x)
        if n > lim:
            x *= lim / n
    return np.r_[f, t]


@dataclass(frozen=True)
class IDNNLSParams:
    kp: float = 400.0              # joints, 1/s^2
    kd: float = 40.0               # joints, 1/s
    kp_root: float = 400.0         # root position
    kd_root: float = 40.0
    kp_rot: float = 400.0          # root orientation
    kd_rot: float = 40.0
    mu: float = 0.9                # pyramid friction (the model's is 1)
    contact_eps: float = 0.01      # m: a corner this close to the floor is a contact candidate
    reg: float = 1e-6              # Tikhonov weight on lambda, relative to the mean squared column of B_r
    torque_limit: float = 800.0    # N m per dof


class IDNNLS:
    """ID-NNLS (module doc). ``foot_geoms``: the box geoms whose corners are contact candidates."""

    def __init__(self, model: mujoco.MjModel, foot_geoms, params: IDNNLSParams = IDNNLSParams()):
        self.p, self.geoms = params, [int(g) for g in foot_geoms]
        self.mass = float(np.sum(model.body_mass))
        self.M = np.zeros((model.nv, model.nv))
        self._jac = np.zeros((3, model.nv))
        p = params
        self._edges = np.array([[p.mu, 0, 1], [-p.mu, 0, 1], [0, p.mu, 1], [0, -p.mu, 1]], np.float64)  # (4, 3)

    def contact_basis(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """B (nv, 4P): generalised forces of the unit pyramid edges at the P candidate corners."""
        cols = []
        for g in self.geoms:
            for x in box_corners(model, data, g):
                if x[2] < self.p.contact_eps:
                    mujoco.mj_jac(model, data, self._jac, None, x, model.geom_bodyid[g])
                    cols.append(self._jac.T @ self._edges.T)
        return np.concatenate(cols, axis=1) if cols else np.zeros((model.nv, 0))

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData, q_ref: np.ndarray, v_ref: np.ndarray,
                 a_ref: np.ndarray, assist: float = 0.0) -> np.ndarray:
        """(nv,) generalised force toward the set point (q_ref (nq,), v_ref, a_ref (nv,)); ``assist``: the
        ablation's bound in body weights (0: none, out[0:6] == 0)."""
        p, q, v = self.p, data.qpos, data.qvel
        qdd = np.array(a_ref, np.float64, copy=True)
        qdd[0:3] += p.kp_root * (q_ref[0:3] - q[0:3]) + p.kd_root * (v_ref[0:3] - v[0:3])
        qdd[3:6] += p.kp_rot * root_rot_error(q_ref, q) + p.kd_rot * (v_ref[3:6] - v[3:6])
        ball_pd(model, q, v, q_ref, v_ref, p.kp, p.kd, qdd)
        mujoco.mj_fullM(model, data, self.M)
        M = self.M
        h = data.qfrc_bias - data.qfrc_passive
        wa = assist_wrench(data, M, self.mass, q_ref, v_ref, assist)
        h[0:6] -= wa                                            # the assist is known to the plan
        B = self.contact_basis(model, data)
        fc = np.zeros(model.nv)
        if B.shape[1]:
            A, b = B[0:6], M[0:6] @ qdd + h[0:6]
            n = A.shape[1]
            s = np.sqrt(p.reg * max(np.sum(A * A) / n, 1e-12))
            lam, _ = nnls(np.r_[A, s * np.eye(n)], np.r_[b, np.zeros(n)], maxiter=50 * n)
            fc = B @ lam
        qdd[0:6] = np.linalg.solve(M[0:6, 0:6], fc[0:6] - h[0:6] - M[0:6, 6:] @ qdd[6:])
        out = np.zeros(model.nv)
        out[6:] = np.clip(M[6:] @ qdd + h[6:] - fc[6:], -p.torque_limit, p.torque_limit)
        out[0:6] = wa
        return out


@dataclass(frozen=True)
class MJIDParams:
    kp: float = 400.0              # joints (1/s^2, 1/s)
    kd: float = 40.0
    kp_o: float = 400.0            # root orientation
    kd_o: float = 40.0
    kp_c: float = 100.0            # centre of mass
    kd_c: float = 20.0
    kp_f: float = 400.0            # swing foot pose
    kd_f: float = 40.0
    w_joint: float = 1.0
    w_ori: float = 5.0
    w_com: float = 30.0
    w_swing: float = 30.0
    w_tau: float = 1e-3            # ridge on tau - tau0, in units of m g x 1 m
    contact_eps: float = 0.01      # m: a foot box with a corner this low touches
    clearance: float = 0.015       # m: swing-foot target lift (smoothed swing indicator x this)
    torque_limit: float = 800.0
    n_iter: int = 2                # linearisations per substep


class MJID:
    """MJID (module doc). ``feet``: [(body, box geom)] of the swing-tracked foot bodies (heels, not toes)."""

    def __init__(self, model: mujoco.MjModel, feet, params: MJIDParams = MJIDParams()):
        if mujoco.mj_isSparse(model):
            raise ValueError("MJID reads efc_J as a dense (nefc, nv) matrix: use a dense-Jacobian model")
        self.p, self.feet = params, [(int(b), int(g)) for b, g in feet]
        self.mass = float(np.sum(model.body_mass))
        self.M = np.zeros((model.nv, model.nv))
        self._jp, self._jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        self._dp, self._dr = np.zeros((3, model.nv)), np.zeros((3, model.nv))

    def _foot_rows(self, model, data, ref: dict, rows_a: list, rows_b: list) -> None:
        p, e = self.p, np.zeros(3)
        for k, (b, g) in enumerate(self.feet):
            touch = bool((box_corners(model, data, g)[:, 2] < p.contact_eps).any())
            if touch and ref["contact"][k]:
                continue                                        # stance: the contacts hold it, no task row
            mujoco.mj_jacBody(model, data, self._jp, self._jr, b)
            mujoco.mj_jacDot(model, data, self._dp, self._dr, data.xpos[b], b)
            J = np.r_[self._jp, self._jr]
            vel, jdqd = J @ data.qvel, np.r_[self._dp, self._dr] @ data.qvel
            mujoco.mju_subQuat(e, ref["foot_quat"][k], data.xquat[b])
            a = np.r_[ref["foot_acc"][k, 0:3] + p.kp_f * (ref["foot_pos"][k] - data.xpos[b])
                      + p.kd_f * (ref["foot_vel"][k, 0:3] - vel[0:3]),
                      ref["foot_acc"][k, 3:6] + p.kp_f * (data.xmat[b].reshape(3, 3) @ e)
                      + p.kd_f * (ref["foot_vel"][k, 3:6] - vel[3:6])]
            if touch:                                           # a touching swing foot: never push it down
                a[2] = max(a[2], 0.0)
            rows_a.append(p.w_swing * J)
            rows_b.append(p.w_swing * (a - jdqd))

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData, ref: dict, assist: float = 0.0) -> np.ndarray:
        """(nv,) generalised force toward the substep's reference ``ref`` (q, v, a; com, com_vel, com_acc (3,);
        foot_pos (K, 3), foot_quat (K, 4), foot_vel, foot_acc (K, 6) world; contact (K,) bool, K = len(feet)).
        ``data.qfrc_applied`` must hold the previous substep's force (tau0, where ``mj_forward`` linearised);
        ``data`` is left forwarded at the last linearisation."""
        p, nv, m = self.p, model.nv, self.mass
        tau0 = data.qfrc_applied[6:].copy()
        mujoco.mj_fullM(model, data, self.M)
        wa = assist_wrench(data, self.M, m, ref["q"], ref["v"], assist)
        data.qfrc_applied[0:6] = wa
        if assist > 0:
            mujoco.mj_forward(model, data)                      # the assist inside MuJoCo's forward call
        q, v = data.qpos, data.qvel
        qdd = np.array(ref["a"], np.float64, copy=True)
        ball_pd(model, q, v, ref["q"], ref["v"], p.kp, p.kd, qdd)
        ao = ref["a"][3:6] + p.kp_o * root_rot_error(ref["q"], q) + p.kd_o * (ref["v"][3:6] - v[3:6])
        rows_a = [np.c_[np.zeros((nv - 6, 6)), np.eye(nv - 6)] * p.w_joint, np.c_[np.zeros((3, 3)), np.eye(3),
                                                                               np.zeros((3, nv - 6))] * p.w_ori]
        rows_b = [p.w_joint * qdd[6:], p.w_ori * ao]
        self._foot_rows(model, data, ref, rows_a, rows_b)
        mujoco.mj_jacSubtreeCom(model, data, self._jp, 1)
        com, comv = data.subtree_com[1].copy(), self._jp @ v
        cdd = ref["com_acc"] + p.kp_c * (ref["com"] - com) + p.kd_c * (ref["com_vel"] - comv)
        mujoco.mj_fullM(model, data, self.M)
        M = self.M
        rows_a.append(p.w_com * M[0:3] / m)
        rows_b.append(p.w_com * (cdd + np.array([0.0, 0.0, G]) - data.qfrc_bias[0:3] / m))
        A, b = np.concatenate(rows_a), np.concatenate(rows_b)
        s_tau = p.w_tau / (m * G)
        tau = tau0.copy()
        for it in range(p.n_iter):
            qacc0 = data.qacc.copy()
            act = data.efc_state[:data.nefc] == mujoco.mjtConstraintState.mjCNSTRSTATE_QUADRATIC
            H = M.copy()
            Je = data.efc_J[:data.nefc * nv].reshape(data.nefc, nv)[act]
            if len(Je):
                H += Je.T @ (data.efc_D[:data.nefc][act][:, None] * Je)
            HS = np.linalg.solve(H, np.eye(nv)[:, 6:])          # (nv, nv - 6): d qacc / d tau
            AH = A @ HS
            Z = np.r_[AH, s_tau * np.eye(nv - 6)]
            r = np.r_[b - A @ qacc0 + AH @ tau, s_tau * tau0]
            K = np.linalg.cholesky(Z.T @ Z)
            tau_ls = np.linalg.solve(K.T, np.linalg.solve(K, Z.T @ r))
            if len(Je):                                         # active rows keep a force >= 0: Gc tau <= hh
                Gc = Je @ HS
                viol = Gc @ tau_ls - (data.efc_aref[:data.nefc][act] - Je @ qacc0 + Gc @ tau)
                if np.any(viol > 0):
                    KG = np.linalg.solve(K.T, np.linalg.solve(K, Gc.T))
                    Q = Gc @ KG
                    Q[np.diag_indices_from(Q)] += 1e-9 * np.trace(Q) / len(Q) + 1e-12
                    Lq = np.linalg.cholesky(Q)
                    mu, _ = nnls(Lq.T, np.linalg.solve(Lq, viol), maxiter=30 * len(Q) + 50)
                    tau_ls = tau_ls - KG @ mu
            tau = np.clip(tau_ls, -p.torque_limit, p.torque_limit)
            if it + 1 < p.n_iter:
                data.qfrc_applied[6:] = tau
                data.qfrc_applied[0:6] = wa
                mujoco.mj_forward(model, data)
                now = data.efc_state[:data.nefc] == mujoco.mjtConstraintState.mjCNSTRSTATE_QUADRATIC
                if len(now) == len(act) and np.all(now == act):
                    break
        out = np.zeros(nv)
        out[6:] = tau
        out[0:6] = wa
        return out


@dataclass(frozen=True)
class SimbiconParams:
    gain_scale: float = 1.0        # x the package PD's joint kp (kd stays the model's implicit joint damping)
    kp_pelvis: float = 4000.0      # N m/rad: world-frame pelvis orientation, through the stance hips
    kd_pelvis: float = 400.0       # N m s/rad
    cd: float = 0.2                # rad/m: swing-thigh turn per m of centre-of-mass deviation (horizontal)
    cv: float = 0.05               # rad/(m/s): per m/s of centre-of-mass velocity deviation
    cd_world: float = 0.0          # rad/m: per m of world drift of the centre of mass from the reference's
    max_angle: float = 0.5         # rad: clip of the swing-thigh turn
    swing_world: bool = True       # the swing thigh's target held in the world frame (else the pelvis's)
    swing_foot_world: bool = False  # the swing ankle's target keeps the reference foot's world orientation
    stance_foot_world: bool = False  # so does the stance ankle's (the foot kept as flat as the reference's)
    foot_gain: float = 0.1         # x kp of the stance side's ankle and toes
    stance_rule: bool = True       # stance hips: tau = -tau_pelvis - (the pelvis's other joint torques)
    cancel_damping: bool = False   # stance hips: cancel the model's joint damping there (a pure torque source)
    stance_touch: bool = True      # a side is stance only when labelled down and touching
    contact_eps: float = 0.01      # m: a foot box with a corner this low touches
    stance_ref: float = 0.0        # m, > 0: a side is labelled down when its reference foot is this low (not the labels)
    clearance: float = 0.02        # m: the swing foot's target lifted by this x the swing indicator (leg IK)
    place: str = "hip"             # the balance feedback through "hip" (turn the swing thigh) or "ik" (move the
                                   # swing foot's target by leg x delta, leg IK)
    leg: float = 0.9               # m: leg length for "ik"
    k_vmc: float = 1.0             # weight of the Jacobian-transpose centre-of-mass force through the stance legs
    kp_com: float = 100.0           # 1/s^2: its centre-of-mass PD (the weight m g always in it)
    kd_com: float = 20.0           # 1/s
    torque_limit: float = 3000.0   # N m per dof, on the computed stance-hip torques


class Simbicon:
    """SIMBICON-style balance on the package's PD (module doc). ``feet``: [(foot body, heel box geom)] per side;
    ``kp`` (nv,): the package's joint gains (the model's ``dof_damping`` holds their kd, integrated implicitly)."""

    def __init__(self, model: mujoco.MjModel, feet, kp: np.ndarray, params: SimbiconParams = SimbiconParams()):
        self.p, self.mass = params, float(np.sum(model.body_mass))
        self.kp = np.asarray(kp, np.float64) * params.gain_scale
        self.kd = model.dof_damping.copy()
        self.rd = mujoco.MjData(model)                         # the reference pose's kinematics
        self.sides = []
        for fb, _ in feet:
            b = int(fb)
            chain = [b]
            while int(model.body_parentid[chain[-1]]) != 1:
                chain.append(int(model.body_parentid[chain[-1]]))
            hip = chain[-1]
            sub = [x for x in range(model.nbody) if x == b or int(model.body_parentid[x]) == b]
            geoms = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in sub]
            legs = [x for x in range(model.nbody) if x in chain or x in sub]
            dofs = [d for x in legs for d in range(model.body_dofadr[x], model.body_dofadr[x] + model.body_dofnum[x])]
            ik = [d for x in chain for d in range(model.body_dofadr[x], model.body_dofadr[x] + model.body_dofnum[x])]
            self.sides.append({"foot": b, "hip": hip, "geoms": geoms, "dofs": np.array(dofs), "chain": chain,
                               "ik": np.array(ik)})
        hips = {s["hip"] for s in self.sides}
        self.others = [x for x in range(2, model.nbody) if int(model.body_parentid[x]) == 1
                       and model.body_dofnum[x] == 3 and x not in hips]       # the spine
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))
        self._e = np.zeros(3)
        self.last = {}

    def _touch(self, model, data, side) -> bool:
        return any(bool((box_corners(model, data, g)[:, 2] < self.p.contact_eps).any()) for g in side["geoms"])

    def _normal_force(self, model, data) -> np.ndarray:
        f, out = np.zeros(6), np.zeros(len(self.sides))
        for i in range(data.ncon):
            c = data.contact[i]
            for k, s in enumerate(self.sides):
                if c.geom1 in s["geoms"] or c.geom2 in s["geoms"]:
                    mujoco.mj_contactForce(model, data, i, f)
                    out[k] += abs(f[0])
        return out

    def _dof_world(self, data, body: int, gen: np.ndarray) -> np.ndarray:
        return data.xmat[body].reshape(3, 3) @ gen

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData, ref: dict, assist: float = 0.0) -> np.ndarray:
        """(nv,) generalised force for the substep's reference ``ref``: q (nq,), v (nv,) set point and velocity;
        com, com_vel (3,) the reference's centre of mass; stance (K,) bool, the contact labels per side."""
        p, q, v, nv = self.p, data.qpos, data.qvel, model.nv
        rd = self.rd
        rd.qpos[:] = ref["q"]
        mujoco.mj_kinematics(model, rd)
        mujoco.mj_comPos(model, rd)
        qt = np.array(ref["q"], np.float64, copy=True)
        touch = [self._touch(model, data, s) for s in self.sides]
        label = ref["stance"]
        if p.stance_ref > 0:
            label = [min(box_corners(model, rd, g)[:, 2].min() for g in s["geoms"]) < p.stance_ref for s in self.sides]
        stance = [bool(label[k]) and (touch[k] or not p.stance_touch) for k in range(len(self.sides))]
        mujoco.mj_jacSubtreeCom(model, data, self._jp, 1)
        com, comv = data.subtree_com[1].copy(), self._jp @ v
        # (b) swing thigh: the reference's, turned toward the centre of mass's deviation, in the world frame
        delta = np.zeros(3)
        if any(stance):
            st = [k for k in range(len(self.sides)) if stance[k]]
            ps = np.mean([data.xpos[self.sides[k]["foot"]] for k in st], axis=0)
            ps_ref = np.mean([rd.xpos[self.sides[k]["foot"]] for k in st], axis=0)
            d = (com - ps) - (ref["com"] - ps_ref)
            delta = p.cd * d + p.cv * (comv - ref["com_vel"]) + p.cd_world * (com - ref["com"])
            delta[2] = 0.0
        rot = np.array([delta[1], -delta[0], 0.0])            # delta x z: moves the foot along delta
        n = np.linalg.norm(rot)
        if n > p.max_angle:
            rot *= p.max_angle / n
            delta[:2] *= p.max_angle / n
        swing = ref.get("swing", np.zeros(len(self.sides)))
        if p.clearance > 0 or p.place == "ik":
            moved = False
            for k, s in enumerate(self.sides):
                if stance[k]:
                    continue
                o = np.array([0.0, 0.0, p.clearance * swing[k]])
                if p.place == "ik":
                    o[:2] += p.leg * delta[:2]
                if not o.any():
                    continue
                mujoco.mj_jacBody(model, rd, self._jp, self._jr, s["foot"])
                J = np.r_[self._jp, self._jr][:, s["ik"]]
                dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), np.r_[o, 0.0, 0.0, 0.0])
                for x in s["chain"]:
                    da, qa = model.body_dofadr[x], model.jnt_qposadr[model.body_jntadr[x]]
                    i0 = int(np.flatnonzero(s["ik"] == da)[0])
                    mujoco.mju_quatIntegrate(qt[qa:qa + 4], dq[i0:i0 + 3], 1.0)
                moved = True
            if moved:
                rd.qpos[:] = qt
                mujoco.mj_kinematics(model, rd)
            if p.place == "ik":
                n = 0.0                                         # no thigh turn on top
        parent, inv = np.zeros(4), np.zeros(4)
        for k, s in enumerate(self.sides):
            if stance[k]:
                continue
            h = s["hip"]
            qw = rd.xquat[h].copy()
            if n > 0:
                mujoco.mju_quatIntegrate(qw, rd.xmat[h].reshape(3, 3).T @ rot, 1.0)   # world turn, body-frame arg
            frame = data.xquat[1] if p.swing_world else rd.xquat[1]
            mujoco.mju_mulQuat(parent, frame, model.body_quat[h])
            mujoco.mju_negQuat(inv, parent)
            qa = model.jnt_qposadr[model.body_jntadr[h]]
            mujoco.mju_mulQuat(qt[qa:qa + 4], inv, qw)
        for k, s in enumerate(self.sides):
            if (p.stance_foot_world if stance[k] else p.swing_foot_world):
                f = s["foot"]
                pf = int(model.body_parentid[f])
                mujoco.mju_mulQuat(parent, data.xquat[pf], model.body_quat[f])
                mujoco.mju_negQuat(inv, parent)
                qa = model.jnt_qposadr[model.body_jntadr[f]]
                mujoco.mju_mulQuat(qt[qa:qa + 4], inv, rd.xquat[f])
        # the PD of eq. 1 toward qt (the -kd qdot is the model's implicit damping)
        out = np.zeros(nv)
        kp = self.kp
        if p.foot_gain != 1.0:
            kp = kp.copy()
            for k, s in enumerate(self.sides):
                if stance[k]:
                    for x in range(model.nbody):
                        if x == s["foot"] or int(model.body_parentid[x]) == s["foot"]:
                            da = model.body_dofadr[x]
                            kp[da:da + 3] *= p.foot_gain
        for j in range(1, model.njnt):
            qa, da = model.jnt_qposadr[j], model.jnt_dofadr[j]
            mujoco.mju_subQuat(self._e, qt[qa:qa + 4], q[qa:qa + 4])
            out[da:da + 3] = kp[da:da + 3] * self._e + self.kd[da:da + 3] * ref["v"][da:da + 3]
        # (c) Jacobian-transpose centre-of-mass force through the stance legs, split by their normal force
        fn = self._normal_force(model, data)
        st = [k for k in range(len(self.sides)) if stance[k]]
        share = np.zeros(len(self.sides))
        if st:
            tot = sum(fn[k] for k in st)
            for k in st:
                share[k] = fn[k] / tot if tot > 1e-6 else 1.0 / len(st)
        if p.k_vmc > 0 and st:
            F = self.mass * (np.array([0.0, 0.0, G]) + p.kp_com * (ref["com"] - com) + p.kd_com * (ref["com_vel"] - comv))
            for k in st:
                s = self.sides[k]
                mujoco.mj_jac(model, data, self._jp, None, data.xpos[s["foot"]], s["foot"])
                out[s["dofs"]] -= p.k_vmc * share[k] * (self._jp[:, s["dofs"]].T @ F)
        # (a) the pelvis held in the world frame by the stance hips: sum of their world torques = -tau_pelvis - others
        tau_p = np.zeros(3)
        if p.stance_rule and st:
            mujoco.mju_subQuat(self._e, ref["q"][3:7], q[3:7])
            R, Rr = data.xmat[1].reshape(3, 3), rd.xmat[1].reshape(3, 3)
            tau_p = p.kp_pelvis * (R @ self._e) + p.kd_pelvis * (Rr @ ref["v"][3:6] - R @ v[3:6])
            rest = -tau_p
            for b in self.others + [self.sides[k]["hip"] for k in range(len(self.sides)) if not stance[k]]:
                da = model.body_dofadr[b]
                rest -= self._dof_world(data, b, out[da:da + 3] - self.kd[da:da + 3] * v[da:da + 3])
            for k in st:
                h = self.sides[k]["hip"]
                da = model.body_dofadr[h]
                g = data.xmat[h].reshape(3, 3).T @ (share[k] * rest)
                if p.cancel_damping:
                    g += self.kd[da:da + 3] * v[da:da + 3]
                out[da:da + 3] = np.clip(g, -p.torque_limit, p.torque_limit)
        self.last = {"com_vel": comv, "stance": stance, "touch": touch, "delta": delta, "share": share, "tau_pelvis": tau_p}
        out[0:6] = assist_wrench(data, self.M(model, data), self.mass, ref["q"], ref["v"], assist) if assist > 0 else 0.0
        return out

    def M(self, model, data) -> np.ndarray:
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        return M


__all__ = ["IDNNLS", "MJID", "G", "IDNNLSParams", "MJIDParams", "Simbicon", "SimbiconParams", "assist_wrench", "box_corners"]

"""Two joint-torque-only tracking controllers tried for issue 19, measured by ``controller_study.py``.

They are research code, not the package's controller (``pomp_jax.sim.controller``): at zero external wrench
neither meets the replay target (docs/physics.md, "Toward a controller without the root assist"). Both run in
C MuJoCo (float64 NumPy) once per physics substep on an ``MjData`` that holds ``mj_forward``'s quantities of the
current state, and return the generalised force (nv,) to write into ``qfrc_applied``: exactly 0 on the free
root's dofs 0..5, unless the ablation assist of ``assist_wrench`` is asked for. The model handed in must have
``dof_damping`` 0 (the controller computes the whole joint torque). MuJoCo's conventions: world z up; the free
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


__all__ = ["IDNNLS", "MJID", "G", "IDNNLSParams", "MJIDParams", "assist_wrench", "box_corners"]

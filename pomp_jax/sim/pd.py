"""PD servo, paper eq. (1): tau = kp * (q_target - q) - kd * qdot, per DOF, gains per joint group.

Ball joints use the axis-angle of conj(q) * q_target (child frame, MuJoCo's ball-dof frame) as the error.
With ``damping_in_model`` (default) the -kd*qdot term is given to MuJoCo as joint damping, which its Euler
integrator treats implicitly: the same law, but stable at larger timesteps. The root gets a residual force
and torque PD toward the target root pose whose norms are bounded (0 = none: fully physical).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pomp_jax.sim.pose import PoseMap
from pomp_jax.motion import rotations as R


# Before calibration (kd = kp / 10): kept for tests that pin the old behaviour.
LEGACY_GAINS = (("default", 300.0, 30.0), ("torso", 600.0, 60.0), ("neck", 150.0, 15.0), ("arm", 150.0, 15.0),
                ("leg", 600.0, 60.0), ("foot", 200.0, 20.0))


@dataclass(frozen=True)
class PDConfig:
    """Gains (kp N m/rad, kd N m s/rad) per group; root residual gains in N/m, N s/m, N m/rad, N m s/rad.

    Defaults: calibrated by ``experiments/calibrate_pd.py`` on 6 Bandai-2 training clips (docs/physics.md):
    kp per group below, kd = 2 sqrt(kp M_dd) (``damping_ratio`` = 1, critical), so the table's kd is unused.
    "neck" had no measurable effect (set to 600) and "default" (no Bandai joint) takes the arm value."""

    gains: tuple[tuple[str, float, float], ...] = (
        ("default", 9600.0, 0.0), ("torso", 38400.0, 0.0), ("neck", 600.0, 0.0), ("arm", 9600.0, 0.0),
        ("leg", 19200.0, 0.0), ("foot", 12800.0, 0.0))
    damping_in_model: bool = True
    damping_ratio: float = 1.0        # > 0: kd = 2 ratio sqrt(kp M_dd) per dof (M_dd: mass-matrix diagonal at
                                      # the reference pose, armature included), replacing the table's kd
    root_kp_pos: float = 24000.0
    root_kd_pos: float = 300.0        # replaced by 2 ratio sqrt(kp m) when damping_ratio > 0 (with_root_damping)
    root_kp_rot: float = 96000.0
    root_kd_rot: float = 150.0
    root_force_limit: float = 0.0     # N; 0: no residual force
    root_torque_limit: float = 0.0    # N m; 0: no residual torque


GRAVITY = 9.81      # m/s^2


LEGACY_PD = PDConfig(gains=LEGACY_GAINS, damping_ratio=0.0, root_kp_pos=3000.0, root_kd_pos=300.0,
                     root_kp_rot=1500.0, root_kd_rot=150.0)


def root_bounded_pd(pd: PDConfig, mass: float, height: float, bound: float) -> PDConfig:
    """``pd`` with the residual root force/torque limits set from ``bound`` body weights."""
    w = bound * mass * GRAVITY
    return replace(pd, root_force_limit=float(w), root_torque_limit=float(w * height))



def dof_gains(pm: PoseMap, groups: dict[str, str], names: tuple[str, ...], config: PDConfig):
    """kp, kd (nv,) numpy; root dofs get 0 (the root is driven by the residual only)."""
    table = {g: (kp, kd) for g, kp, kd in config.gains}
    kp, kd = np.zeros(pm.nv), np.zeros(pm.nv)
    for j, d in zip(pm.ball, pm.ball_dadr):
        p, v = table.get(groups.get(names[j], "default"), table["default"])
        kp[d:d + 3], kd[d:d + 3] = p, v
    return kp, kd


def model_gains(model, pm: PoseMap, groups: dict[str, str], names: tuple[str, ...], config: PDConfig):
    """``dof_gains`` with kd from ``damping_ratio`` when it is > 0 (needs the compiled C model)."""
    kp, kd = dof_gains(pm, groups, names, config)
    if config.damping_ratio > 0:
        kd = 2.0 * config.damping_ratio * np.sqrt(kp * dof_inertia(model))
    return kp, kd


def with_root_damping(config: PDConfig, model) -> PDConfig:
    """With ``damping_ratio`` > 0: the root residual's kd = 2 ratio sqrt(kp M) too (M: body mass for the
    force, mean root rotational inertia for the torque); otherwise ``config`` unchanged."""
    if config.damping_ratio <= 0:
        return config
    M = dof_inertia(model)
    z = config.damping_ratio
    return replace(config, root_kd_pos=float(2 * z * np.sqrt(config.root_kp_pos * M[0])),
                   root_kd_rot=float(2 * z * np.sqrt(config.root_kp_rot * M[3:6].mean())))


def dof_inertia(model) -> np.ndarray:
    """(nv,) diagonal of the joint-space mass matrix at qpos0 (kg m^2 for rotational dofs)."""
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    return np.diag(M).copy()


def _clip_norm(v, limit):
    n = jnp.linalg.norm(v)
    return v * jnp.where(n > limit, limit / jnp.maximum(n, 1e-12), 1.0)


def pd_torques(pm: PoseMap, kp: jax.Array, kd: jax.Array, qpos: jax.Array, qvel: jax.Array,
               target_qpos: jax.Array, config: PDConfig, target_qvel: jax.Array | None = None,
               root_scale: jax.Array | None = None, dof_scale: jax.Array | None = None) -> jax.Array:
    """Generalised forces (nv,) in MuJoCo's dof frames for qpos/target (nq,), qvel (nv,).

    ``root_scale`` (optional, () traced): multiplies the residual root force / torque limits (the loops'
    push schedule, ``perturb.residual_scale``); a limit of 0 in ``config`` stays off. ``dof_scale`` (nv,)
    (optional) scales the joints' kp and set-point velocity torques (a pulled limb, ``step.pull_dof_scale``).

    ``target_qvel`` (nv,) (optional, MuJoCo dof frames): a moving set point, the damping term becomes
    kd (qdot* - qdot) (with ``damping_in_model`` the +kd qdot* part is added here explicitly)."""
    qfrc = jnp.zeros(pm.nv, qpos.dtype)
    if pm.ball:
        qi = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        di = np.asarray(pm.ball_dadr)[:, None] + np.arange(3)[None]
        err = R.quat_to_axis_angle(R.quat_mul(R.quat_conj(qpos[qi]), target_qpos[qi]))          # (B, 3) child frame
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
        e = R.quat_to_axis_angle(R.quat_mul(target_qpos[3:7], R.quat_conj(q)))                     # world frame
        w = R.quat_rotate(q, qvel[3:6] - tv[3:6])                                # body -> world
        t = _clip_norm(config.root_kp_rot * e - config.root_kd_rot * w, config.root_torque_limit * rs)
        qfrc = qfrc.at[3:6].set(R.quat_rotate(R.quat_conj(q), t))
    return qfrc


class NumpyPD:
    """The same law as ``pd_torques`` in float64 numpy for C MuJoCo replay (no JAX dispatch per substep).

    Index tables are built once; ``__call__(qpos, qvel, target_qpos) -> qfrc (nv,)``."""

    def __init__(self, pm: PoseMap, kp, kd, config: PDConfig):
        self.cfg = config
        self.nv = pm.nv
        self.qi = (np.asarray(pm.ball_qadr, np.int64)[:, None] + np.arange(4)[None]).reshape(-1)
        self.di = (np.asarray(pm.ball_dadr, np.int64)[:, None] + np.arange(3)[None]).reshape(-1)
        self.nb = len(pm.ball)
        kp, kd = np.asarray(kp, np.float64), np.asarray(kd, np.float64)
        self.kp_b, self.kd_b = kp[self.di], kd[self.di]
        self.adr = list(zip((int(a) for a in pm.ball_qadr), (int(a) for a in pm.ball_dadr)))
        self._err = np.zeros((self.nb, 3))

    def __call__(self, qpos: np.ndarray, qvel: np.ndarray, target_qpos: np.ndarray,
                 target_qvel: np.ndarray | None = None, root_scale: float = 1.0,
                 dof_scale: np.ndarray | None = None) -> np.ndarray:
        cfg = self.cfg
        qfrc = np.zeros(self.nv)
        err = self._err
        for k, (qa, da) in enumerate(self.adr):
            # mju_subQuat(res, qa, qb): qb * exp(res) = qa, i.e. res = log(conj(q) q*) in the child frame
            mujoco.mju_subQuat(err[k], target_qpos[qa:qa + 4], qpos[qa:qa + 4])
        if self.nb:
            tau = self.kp_b * err.reshape(-1)
            if not cfg.damping_in_model:
                tau -= self.kd_b * qvel[self.di]
            if target_qvel is not None:
                tau += self.kd_b * target_qvel[self.di]
            if dof_scale is not None:
                tau *= dof_scale[self.di]
            qfrc[self.di] = tau
        dv = qvel if target_qvel is None else qvel - target_qvel
        if cfg.root_force_limit > 0:
            f = cfg.root_kp_pos * (target_qpos[0:3] - qpos[0:3]) - cfg.root_kd_pos * dv[0:3]
            qfrc[0:3] = _np_clip_norm(f, cfg.root_force_limit * root_scale)
        if cfg.root_torque_limit > 0:
            # pd_torques: world torque kp log(t conj(q)) - kd w_world, clipped, rotated into the body frame;
            # in the body frame that is kp log(conj(q) t) - kd qvel[3:6] (the norm clip is rotation invariant)
            e = np.zeros(3)
            mujoco.mju_subQuat(e, target_qpos[3:7], qpos[3:7])
            qfrc[3:6] = _np_clip_norm(cfg.root_kp_rot * e - cfg.root_kd_rot * dv[3:6],
                                      cfg.root_torque_limit * root_scale)
        return qfrc


def _np_clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.sqrt(v @ v))
    return v * (limit / n) if n > limit else v

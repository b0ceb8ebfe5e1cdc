"""PD gains and limits of the controller (``sim.controller``, paper eq. (1)): ``PDConfig``, the per-dof gains of a
model, the root residual's damping and its bound in body weights.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from pomp_jax.sim.pose import PoseMap

# Before calibration (kd = kp / 10): kept for tests that pin the old behaviour.
LEGACY_GAINS = (("default", 300.0, 30.0), ("torso", 600.0, 60.0), ("neck", 150.0, 15.0), ("arm", 150.0, 15.0),
                ("leg", 600.0, 60.0), ("foot", 200.0, 20.0))


@dataclass(frozen=True)
class PDConfig:
    """Gains (kp N m/rad, kd N m s/rad) per group; root residual gains in N/m, N s/m, N m/rad, N m s/rad.

    Defaults: kp per group from ``experiments/calibrate_pd.py`` (docs/physics.md); kd = 2 sqrt(kp M_dd)
    (``damping_ratio`` = 1, critical), so the table's kd is unused; "default" takes the arm value."""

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

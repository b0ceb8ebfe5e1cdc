"""Refit a per-clip model's foot colliders to the clip's stance frames (the replay's ``SimulateConfig.fit_feet``).

The character's foot boxes are built once, on the reference pose's foot turned flat (``character.py``), so in a
clip's stance frames a box can tilt off the floor or hover above it: on Bandai-2 walks, one foot's heel and toe
boxes stand ~28 mm above the floor through its stance while the other stands on its toe box. The refit moves each
foot collider box (geom g on body b, contact column c of prepare's ``contacts``) within its body frame:

1. stance frames S = {i : contacts[i, c] > 0.5} of the target poses (needs ``min_frames`` of them);
2. tilt: u = normalise(mean over S of R_b(i)^T e_up), the floor normal seen from the body; the box axis closest
   to u is turned onto u about the box centre (angle clipped to ``max_tilt_deg``);
3. shift: along u, so that the ``quantile`` (median) over S of the box's lowest corner above the terrain
   (``clearance.geom_clearance``) is 0 (two passes; clipped to ``max_shift`` metres).

MuJoCo compiles these geoms with ``geom_sameframe`` != 0 (their pose is taken from the body's inertial frame and
``geom_pos`` / ``geom_quat`` are ignored), so the refit sets it to 0 for every geom it moves. Body masses and
inertias are not recomputed (the boxes move by millimetres to centimetres). Only the C model handed in changes;
MJX models compiled from it before the refit do not see it.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from pomp_jax.sim.clearance import geom_clearance
from pomp_jax.sim.terrain import Terrain

_UP = np.array([0.0, 0.0, 1.0])          # MuJoCo world up (canonical +Y)


def _body_up(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, body: int) -> np.ndarray:
    """(3,) unit mean, over the poses ``qpos`` (S, nq), of world up in ``body``'s frame."""
    ups = np.zeros(3)
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        ups += data.xmat[body].reshape(3, 3).T @ _UP
    return ups / max(np.linalg.norm(ups), 1e-12)


def _tilt(model: mujoco.MjModel, g: int, up_body: np.ndarray, max_tilt: float) -> float:
    """Turn box ``g``'s axis closest to ``up_body`` onto it (in place); returns the angle (rad)."""
    rg = np.zeros(9)
    mujoco.mju_quat2Mat(rg, model.geom_quat[g])
    rg = rg.reshape(3, 3)                                   # columns: the box axes in the body frame
    ax = int(np.argmax(np.abs(rg.T @ up_body)))
    a = rg[:, ax] * np.sign(rg[:, ax] @ up_body)
    v = np.cross(a, up_body)
    s = float(np.linalg.norm(v))
    angle = min(float(np.arctan2(s, a @ up_body)), max_tilt)
    if s < 1e-9 or angle <= 0.0:
        return 0.0
    dq, nq = np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(dq, v / s, angle)
    mujoco.mju_mulQuat(nq, dq, model.geom_quat[g])
    model.geom_quat[g] = nq
    return angle


def fit_foot_colliders(model: mujoco.MjModel, target_qpos: np.ndarray, contacts: np.ndarray,
                       geoms: Sequence[int], columns: Sequence[int], terrain: Terrain | None = None, *,
                       quantile: float = 50.0, min_frames: int = 3, max_tilt_deg: float = 30.0,
                       max_shift: float = 0.1) -> dict[int, dict[str, float]]:
    """In place on ``model``: refit the box geoms ``geoms`` (their contact columns ``columns`` of ``contacts``
    (F, C), target poses ``target_qpos`` (F, nq) placed on ``terrain``; None or flat: y = 0) as the module doc
    says. Returns {geom id: {"tilt_deg", "shift_mm", "stance_frames"}} for the geoms refitted (a geom with fewer
    than ``min_frames`` stance frames, or not a box, is left as built)."""
    tq = np.asarray(target_qpos, np.float64)
    con = np.asarray(contacts) > 0.5
    data = mujoco.MjData(model)
    out: dict[int, dict[str, float]] = {}
    for g, c in zip(geoms, columns):
        g = int(g)
        frames = np.nonzero(con[:, c])[0]
        if len(frames) < min_frames or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            continue
        model.geom_sameframe[g] = 0           # else MuJoCo keeps taking the pose from the inertial frame
        up_body = _body_up(model, data, tq[frames], int(model.geom_bodyid[g]))
        angle = _tilt(model, g, up_body, np.radians(max_tilt_deg))
        shift = 0.0
        for _ in range(2):
            low = geom_clearance(model, tq[frames], [g], terrain, data)[:, 0]
            step = float(np.clip(np.percentile(low, quantile), -max_shift - shift, max_shift - shift))
            model.geom_pos[g] -= step * up_body
            shift += step
        out[g] = {"tilt_deg": float(np.degrees(angle)), "shift_mm": 1000.0 * shift, "stance_frames": len(frames)}
    return out


__all__ = ["fit_foot_colliders"]

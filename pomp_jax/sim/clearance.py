"""How far a pose's colliders are above the terrain, lifting a pose out of it, and set points between targets.

NumPy / C MuJoCo (many qpos, offline replay and the C runner): ``lowest_points``, ``clearance``,
``geom_clearance`` (per geom, each box corner against the terrain under it; evaluation), ``foot_collider_clearance``
(poses dressed in a character's foot colliders), ``substep_targets``.
JAX (jittable, vmappable, the MJX runner): ``collider_clearance`` (``clearance`` for one qpos with MJX
kinematics), ``lift_qpos``, ``on_ground``, ``target_velocity``, ``substep_qpos``, ``blend_poses``.
The lowest point of a geom: box corners, capsule and sphere bottoms; the terrain height is read under the
centre of the lowest geom (``terrain.height_at``; flat or None: y = 0).
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pomp_jax.errors import PompInputError
from pomp_jax.motion import rotations as R
from pomp_jax.sim.character import foot_colliders
from pomp_jax.sim.pose import Pose, PoseMap, make_pose_map, pose_to_qpos, poses_to_qpos_np
from pomp_jax.sim.scene import build_model
from pomp_jax.sim.terrain import Terrain, height_at

GROUND_CLEARANCE = 0.002      # m, between the lowest collider and the terrain when a character starts
TRACK_VELOCITY = ("none", "root", "all")
_BOX, _CAPSULE, _SPHERE = (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CAPSULE),
                           int(mujoco.mjtGeom.mjGEOM_SPHERE))


def _geom_tables(mj_model: mujoco.MjModel, geoms) -> tuple[np.ndarray, ...]:
    g = np.asarray(geoms, np.int64)
    typ = np.asarray(mj_model.geom_type, np.int64)[g]
    size = np.asarray(mj_model.geom_size, np.float64)[g]
    bad = [int(i) for i, t in zip(g, typ) if int(t) not in (_BOX, _CAPSULE, _SPHERE)]
    if bad:
        raise PompInputError(f"collider geoms {bad} are not boxes, capsules or spheres (no lowest-point rule)",
                             field="collider_geoms")
    return g, typ, size


def lowest_points(model: mujoco.MjModel, qpos: np.ndarray, geoms, data: mujoco.MjData | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Lowest point of the geoms ``geoms`` at each qpos (F, nq) (boxes, capsules, spheres): canonical
    height (F,) and the canonical (x, z) (F, 2) of the geom centre it belongs to. ``data``: a scratch
    ``MjData`` to compute the kinematics in (per-frame callers; default a new one)."""
    d = mujoco.MjData(model) if data is None else data
    g = np.asarray(geoms)
    size = model.geom_size[g]
    typ = model.geom_type[g]
    pos = np.empty((len(qpos), len(g), 3))
    rot = np.empty((len(qpos), len(g), 3, 3))
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        pos[i] = d.geom_xpos[g]
        rot[i] = d.geom_xmat[g].reshape(-1, 3, 3)
    z = pos[..., 2].copy()                                           # (F, G) MuJoCo z = canonical height
    z -= np.where(typ == mujoco.mjtGeom.mjGEOM_BOX, np.einsum("fgk,gk->fg", np.abs(rot[:, :, 2, :]), size), 0.0)
    z -= np.where(typ == mujoco.mjtGeom.mjGEOM_CAPSULE, size[:, 0] + np.abs(rot[:, :, 2, 2]) * size[:, 1], 0.0)
    z -= np.where(typ == mujoco.mjtGeom.mjGEOM_SPHERE, size[:, 0], 0.0)
    k = np.argmin(z, axis=1)
    f = np.arange(len(qpos))
    out, xz = z[f, k], pos[f, k][:, [1, 0]]          # MuJoCo (x, y, z) = canonical (z, x, y)
    return out, xz


def clearance(model: mujoco.MjModel, qpos: np.ndarray, geoms, terrain: Terrain | None = None,
              data: mujoco.MjData | None = None) -> np.ndarray:
    """(F,) height of the geoms' lowest point above the terrain (None or flat: above y = 0), metres."""
    low, xz = lowest_points(model, qpos, geoms, data)
    if terrain is None or terrain.flat:
        return low
    return low - np.asarray(height_at(terrain, jnp.asarray(xz, jnp.float32)), np.float64)


def collider_geom_ids(model: mujoco.MjModel, names) -> np.ndarray:
    """Geom ids (G,) of the colliders ``names`` (the scene's ``"c_" + name`` geoms; -1 where absent)."""
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) for n in names])


def geom_clearance(model: mujoco.MjModel, qpos: np.ndarray, geoms, terrain: Terrain | None = None,
                   data: mujoco.MjData | None = None) -> np.ndarray:
    """(F, G) height (m) of each geom's lowest point above the terrain at each qpos (F, nq): a box's lowest
    corner, each of its 8 corners against the terrain under that corner (a box beside a step is measured where
    it is); a capsule's or sphere's bottom against the terrain under its centre (None or flat: above y = 0)."""
    d = mujoco.MjData(model) if data is None else data
    g = np.asarray(geoms)
    size, typ = model.geom_size[g], model.geom_type[g]
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], np.float64)   # (8, 3)
    box = typ == mujoco.mjtGeom.mjGEOM_BOX
    cap = typ == mujoco.mjtGeom.mjGEOM_CAPSULE
    pts = np.empty((len(qpos), len(g), 8, 3))                 # MuJoCo world points per frame and geom
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        xm = d.geom_xmat[g].reshape(-1, 3, 3)
        for k, gk in enumerate(g):
            if box[k]:
                pts[i, k] = d.geom_xpos[gk] + (signs * size[k]) @ xm[k].T
            else:
                pts[i, k] = d.geom_xpos[gk]
                pts[i, k, :, 2] -= size[k, 0] + (abs(xm[k, 2, 2]) * size[k, 1] if cap[k] else 0.0)
    z = pts[..., 2]                                           # MuJoCo z = canonical y
    if terrain is not None and not terrain.flat:              # MuJoCo (x, y) = canonical (z, x)
        xz = pts[..., [1, 0]].reshape(-1, 2)
        z = z - np.asarray(height_at(terrain, jnp.asarray(xz, jnp.float32)), np.float64).reshape(z.shape)
    return z.min(axis=-1)


def foot_collider_clearance(character, ground_offset: float, root: np.ndarray, rotations: np.ndarray,
                            terrain=None) -> np.ndarray:
    """Height (m) of the lowest point of each of the character's foot colliders above the terrain, per frame
    (..., n_colliders), for poses root (..., 3) / rotations (..., J, 4) in the dataset's frame: each pose
    placed in the simulator's world as the closed loop places it (``pose.PoseMap.height_offset`` =
    ``ground_offset``), measured by ``sim.clearance.geom_clearance`` (a box's corners against the terrain
    under each corner). The same measure for every model: a kinematic pose is dressed in the simulated
    character's colliders."""
    model = build_model(character)
    pm = replace(make_pose_map(character, model), height_offset=float(ground_offset))
    feet = foot_colliders(character)
    if not feet:
        raise PompInputError(f"no foot collider among {list(character.colliders)}", field="colliders")
    geoms = collider_geom_ids(model, feet)
    lead = np.shape(root)[:-1]
    q = poses_to_qpos_np(pm, np.reshape(root, (-1, 3)), np.reshape(rotations, (-1,) + np.shape(rotations)[-2:]))
    return geom_clearance(model, q, geoms, terrain).reshape(lead + (len(geoms),))


def substep_targets(model: mujoco.MjModel, prev_qpos: np.ndarray, qpos: np.ndarray, substeps: int,
                    frame_dt: float) -> np.ndarray:
    """(substeps, nq) PD set points for one animation frame that move at constant generalised velocity from
    ``prev_qpos`` (the previous frame's target, nq) to ``qpos`` (this frame's): the s-th is at time
    (s + 1) / substeps of the frame (``mj_integratePos``; the last equals ``qpos``)."""
    v = np.zeros(model.nv)
    mujoco.mj_differentiatePos(model, v, frame_dt, prev_qpos, qpos)
    out = np.repeat(np.asarray(prev_qpos, np.float64)[None], substeps, axis=0)
    for s in range(substeps):
        mujoco.mj_integratePos(model, out[s], v, (s + 1) / substeps * frame_dt)
    return out



def lowest_point(sim, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Lowest point of the sim's collider geoms in ``data`` (kinematics already computed): canonical height ()
    m and canonical (x, z) (2,) of the centre of the geom it belongs to (``lowest_points``)."""
    g, typ, size = _geom_tables(sim.meta.mj_model, sim.meta.collider_geoms)
    pos = data.geom_xpos[g]                                           # (C, 3) MuJoCo world (z up)
    rz = data.geom_xmat[g][:, 2, :]                                   # (C, 3) third row of each rotation
    sz = jnp.asarray(size, pos.dtype)
    box = jnp.sum(jnp.abs(rz) * sz, axis=-1)
    cap = sz[:, 0] + jnp.abs(rz[:, 2]) * sz[:, 1]
    drop = jnp.where(jnp.asarray(typ == _BOX), box, jnp.where(jnp.asarray(typ == _CAPSULE), cap, sz[:, 0]))
    z = pos[:, 2] - drop
    k = jnp.argmin(z)
    return z[k], pos[k, jnp.array([1, 0])]                            # MuJoCo (x, y) = canonical (z, x)


def collider_clearance(sim, qpos: jax.Array, terrain: Terrain | None = None,
                       data: mjx.Data | None = None) -> jax.Array:
    """() m: height of the colliders' lowest point at ``qpos`` (nq,) above ``terrain`` (None or flat: y = 0),
    as ``clearance``. ``data``: an ``mjx.Data`` of ``sim.model`` to run the kinematics in (e.g. the
    simulated state's; its qpos is replaced; default a fresh one)."""
    d = mjx.make_data(sim.model) if data is None else data
    d = mjx.kinematics(sim.model, d.replace(qpos=jnp.asarray(qpos, d.qpos.dtype)))
    low, xz = lowest_point(sim, d)
    if terrain is None or terrain.flat:
        return low
    return low - height_at(terrain, xz).astype(low.dtype)


def lift_qpos(sim, qpos: jax.Array, terrain: Terrain | None = None, data: mjx.Data | None = None) -> jax.Array:
    """``qpos`` raised vertically (MuJoCo z, canonical y) just enough that no collider is below the terrain
    (unchanged when none is): ``CSim(lift_targets=True)``'s target lift."""
    c = collider_clearance(sim, qpos, terrain, data)
    return qpos.at[2].add(jnp.maximum(0.0, -c))


def on_ground(sim, pose: Pose, terrain: Terrain | None = None, gap: float = GROUND_CLEARANCE) -> Pose:
    """``pose`` moved vertically so its colliders' lowest point is ``gap`` m above the terrain (the start
    pose of ``realtime.HostLoop`` and of the MJX loop with ``lift_targets``)."""
    c = collider_clearance(sim, pose_to_qpos(sim.meta.pose_map, pose), terrain)
    root = jnp.asarray(pose.root_pos)
    return Pose(root.at[1].add(gap - c.astype(root.dtype)), pose.rotations)


def target_velocity(pm: PoseMap, prev_qpos: jax.Array, qpos: jax.Array, dt: float, mode: str) -> jax.Array:
    """(nv,) velocity that moves ``prev_qpos`` to ``qpos`` in ``dt`` s (``mj_differentiatePos`` for the free
    root and ball joints, in MuJoCo's dof frames). ``mode`` "root": only the root's horizontal (MuJoCo x, y)
    and rotational components, the vertical root component and the joints zero (``CSim``'s "root");
    "all": every dof; "none": zeros."""
    if mode not in TRACK_VELOCITY:
        raise PompInputError(f"track_velocity={mode!r}; expected one of {TRACK_VELOCITY}", field="track_velocity")
    tv = jnp.zeros(pm.nv, qpos.dtype)
    if mode == "none":
        return tv

    def ang(q1, q2):      # mju_subQuat(q2, q1): q1 * exp(res) = q2, res in the child frame
        return R.quat_to_axis_angle(R.quat_mul(R.quat_conj(q1), q2)) / dt

    lin = (qpos[0:3] - prev_qpos[0:3]) / dt
    tv = tv.at[0:3].set(lin).at[3:6].set(ang(prev_qpos[3:7], qpos[3:7]))
    if mode == "root":
        return tv.at[2].set(0.0)
    if pm.ball:
        qi = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        di = np.asarray(pm.ball_dadr)[:, None] + np.arange(3)[None]
        tv = tv.at[di].set(ang(prev_qpos[qi], qpos[qi]))
    return tv


def substep_qpos(pm: PoseMap, prev_qpos: jax.Array, qpos: jax.Array, w: jax.Array) -> jax.Array:
    """(nq,) set point a fraction ``w`` of the way from ``prev_qpos`` to ``qpos`` at constant generalised
    velocity: root position linearly, the root and ball quaternions by slerp (the geodesic that
    ``mj_integratePos`` follows with ``mj_differentiatePos``'s velocity; ``substep_targets`` in JAX)."""
    w = jnp.asarray(w, qpos.dtype)
    out = qpos.at[0:3].set(prev_qpos[0:3] + w * (qpos[0:3] - prev_qpos[0:3]))
    out = out.at[3:7].set(R.quat_slerp(prev_qpos[3:7], qpos[3:7], w))
    if pm.ball:
        qi = np.asarray(pm.ball_qadr)[:, None] + np.arange(4)[None]
        out = out.at[qi].set(R.quat_slerp(prev_qpos[qi], qpos[qi], w))
    return out


def blend_poses(a: Pose, b: Pose, w) -> Pose:
    """(1 - w) a + w b: root positions linearly, rotations by slerp per joint; JAX or NumPy arrays (the
    MJX loop's and the host loop's start ramp)."""
    xp = R.array_namespace(a.root_pos, b.root_pos, a.rotations, b.rotations, w)
    w = xp.asarray(w, xp.result_type(a.root_pos))
    return Pose((1 - w) * a.root_pos + w * b.root_pos, R.quat_slerp(a.rotations, b.rotations, w))


__all__ = ["GROUND_CLEARANCE", "TRACK_VELOCITY", "lowest_points", "clearance", "collider_geom_ids", "geom_clearance",
           "foot_collider_clearance",
           "substep_targets", "lowest_point", "collider_clearance", "lift_qpos", "on_ground", "target_velocity",
           "substep_qpos", "blend_poses"]

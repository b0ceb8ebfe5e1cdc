"""``pomp simulate DATASET``: replay every prepared clip through the simulator and store what it did.

Per clip (offline, C MuJoCo on the same MJCF as MJX, float64, numpy PD with the law of ``pd.pd_torques``):

1. mocap world joint positions from the clip's canonical local rotations/translations
   (``motion.skeleton.forward_kinematics``);
2. a character for the clip's bone lengths (``build_character``; the reference pose is frame 0 of one
   dataset-wide standing clip, so every clip gets the same joint frames);
3. retargeting (``retarget.retarget_frames``: optimistix LM per frame, warm-started from the mocap rotations
   with welded joints at their reference);
4. PD tracking of the retargeted poses (``substeps`` physics steps per animation frame) on the clip's
   terrain (a plane for flat ground), with a residual root force/torque bounded by ``root_bound`` body
   weights (0: fully physical). Frame 0 starts at the reference pose and velocity;
5. a frame whose simulated joints are more than ``fail_distance`` (0.5 m, as PHC) from the reference (any
   joint) is a tracking failure: the character is reset to the reference pose and velocity of that frame
   and the frame is flagged in ``sim_failed``, so one failure does not poison the rest of the clip.

Stored slots (``features.LATER_SLOTS``): ``sim_positions`` / ``sim_velocities`` (F, J, 3): the simulated
character's joints through the SAME skeleton FK and the same root frame definition as ``prepare``'s
``positions`` / ``velocities`` (the root frame of the simulated motion itself); ``impulses`` (F, C, 3):
contact impulse per collider summed over the frame's substeps (N s), rotated into that root frame (heading
only, like positions); ``sim_failed`` (F,) bool. Frame 0's impulses repeat frame 1's.

Resumable: a clip is skipped when the manifest's ``stages.simulate.clips[name].hash`` equals this run's
config hash and its file holds every slot. ``--workers 2`` replays clips in 2 processes (spawned; the
parent alone writes files and the manifest).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.rotations import quat_mul
from pomp_jax.motion.types import Clip, Skeleton
from pomp_jax.sim.character import C2M, Character, build_character
from pomp_jax.sim.contacts import c_geom_contact_forces
from pomp_jax.sim.pd import NumpyPD, PDConfig, model_gains, with_root_damping
from pomp_jax.sim.pose import PoseMap, make_pose_map, poses_to_qpos_np, qpos_to_poses_np
from pomp_jax.sim.scene import SceneConfig, build_model
from pomp_jax.sim.terrain import Terrain

SLOTS = ("sim_positions", "sim_velocities", "impulses", "sim_failed")
GRAVITY = 9.81
VERSION = 3          # 2: foot boxes built on the foot turned flat (character.foot_stance_rotations)
                     # 3: set point interpolated over each frame's substeps (SimulateConfig.interpolate_targets)


@dataclass(frozen=True)
class SimulateConfig:
    """Replay options. ``root_bound``: residual root force limit in body weights (N = b m g) and torque
    limit b m g h (N m, h = stature); 0 = fully physical. ``fail_distance`` metres (any joint)."""

    substeps: int = 4
    root_bound: float = 1.0
    fail_distance: float = 0.5
    pd: PDConfig = field(default_factory=PDConfig)
    iterations: int = 10
    ls_iterations: int = 10
    retarget_steps: int = 32
    track_velocity: bool = True           # PD damping toward the reference velocity (moving set point)
    reference_clip: str | None = None     # clip whose frame 0 is the character's reference pose (None: auto)
    ground_quantile: float = 25.0         # percentile, over contact frames, of the feet's lowest point = ground
    lift_penetration: bool = True         # raise a target frame whose colliders would sink below the ground
    interpolate_targets: bool = True      # PD set point moves from the previous frame's target to this one's
                                          # over the substeps (else: this frame's target for every substep)


def config_hash(cfg: SimulateConfig, fps: float) -> str:
    """Short hash of everything that changes the stored slots."""
    rec = {"version": VERSION, "fps": fps, **asdict(cfg)}
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------------------------------
# One clip


@dataclass
class ClipResult:
    name: str
    slots: dict[str, np.ndarray]
    mpjpe_mm: float              # mean over frames and simulated joints, world frame
    failures: int
    retarget_rms_mm: float
    mass: float
    frame_error_mm: np.ndarray   # (F,) mean joint error per frame (world, mm)
    joint_error_mm: np.ndarray   # (K,) mean error per simulated joint over frames (world, mm)
    ground: float                # flat ground height used (canonical y, m)
    frames: int
    seconds: float


def substep_targets(model: mujoco.MjModel, prev_qpos: np.ndarray, qpos: np.ndarray, substeps: int,
                    frame_dt: float) -> np.ndarray:
    """(substeps, nq) PD set points for one animation frame that move at constant generalised velocity from
    ``prev_qpos`` (the previous frame's target, nq) to ``qpos`` (this frame's): the s-th is at time
    (s + 1) / substeps of the frame (``mj_integratePos``; the last equals ``qpos``). Holding ``qpos`` for all
    substeps instead leads the body by up to a frame: a running root's target is then ~5 cm ahead at the first
    substep, which saturates the residual root force and puts the body ahead of the mocap (docs/physics.md)."""
    v = np.zeros(model.nv)
    mujoco.mj_differentiatePos(model, v, frame_dt, prev_qpos, qpos)
    out = np.repeat(np.asarray(prev_qpos, np.float64)[None], substeps, axis=0)
    for s in range(substeps):
        mujoco.mj_integratePos(model, out[s], v, (s + 1) / substeps * frame_dt)
    return out


def root_bounded_pd(pd: PDConfig, mass: float, height: float, bound: float) -> PDConfig:
    """``pd`` with the residual root force/torque limits set from ``bound`` body weights."""
    w = bound * mass * GRAVITY
    return replace(pd, root_force_limit=float(w), root_torque_limit=float(w * height))


def character_mass(model: mujoco.MjModel) -> float:
    return float(np.sum(model.body_mass))


def _root_translations(sk: Skeleton, kinds, root: int, trans: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """Local translations placing the root at ``root_pos`` when joints above it have identity rotation."""
    t = np.array(trans, np.float64, copy=True)
    above = sum(t[:, a] for a in range(sk.num_joints) if kinds[a] == "above") if "above" in kinds else 0.0
    t[:, root] = root_pos - above
    return t


class ClipReplayer:
    """Builds the per-clip character/model and runs the C MuJoCo tracking loop (see module docstring)."""

    def __init__(self, skeleton: Skeleton, fps: float, ref_rotations: np.ndarray, cfg: SimulateConfig,
                 terrain: Terrain | None = None, cache: dict | None = None):
        self.sk, self.fps, self.cfg, self.terrain = skeleton, float(fps), cfg, terrain
        self.cache = cache                    # optional {clip name: retarget result} shared between replayers
        self.ref_rotations = np.asarray(ref_rotations, np.float64)

    def setup(self, offsets: np.ndarray, terrain: Terrain | None = None):
        """(character, model, pose map, numpy PD, collider geom ids) for bone lengths ``offsets`` (J, 3) on
        ``terrain`` (None: the replayer's own terrain; a flat one is a plane)."""
        cfg = self.cfg
        terrain = self.terrain if terrain is None else terrain
        ch = build_character(self.sk.replace(offsets=np.asarray(offsets, np.float64)),
                             ref_rotations=self.ref_rotations)
        scene = SceneConfig(timestep=1.0 / (self.fps * cfg.substeps), iterations=cfg.iterations,
                            ls_iterations=cfg.ls_iterations)
        model = build_model(ch, terrain, scene)
        pm = make_pose_map(ch, model)
        pd = self.make_pd(ch, model, pm, cfg.root_bound)
        geoms = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) for n in ch.colliders])
        return ch, model, pm, pd, geoms

    def make_pd(self, ch: Character, model, pm: PoseMap, root_bound: float) -> NumpyPD:
        """The numpy PD of this config with the residual root bound ``root_bound`` body weights (sets the
        model's joint damping when the config integrates damping in the model)."""
        pdc = with_root_damping(root_bounded_pd(self.cfg.pd, character_mass(model), ch.height, root_bound), model)
        kp, kd = model_gains(model, pm, ch.spec.groups, ch.skeleton.names, pdc)
        if pdc.damping_in_model:
            model.dof_damping[:] = kd
        return NumpyPD(pm, kp, kd, pdc)

    def retarget(self, ch: Character, rotations: np.ndarray, translations: np.ndarray, world: np.ndarray):
        """Retargeted (root_pos (F, 3), rotations (F, J, 4), rms (F,)) from mocap FK ``world`` (F, J, 3)."""
        from pomp_jax.sim.retarget import retarget_frames

        sim_j = [j for j, k in enumerate(ch.kinds) if k != "above"]
        fixed = np.array([k == "fixed" for k in ch.kinds])
        init = np.where(fixed[None, :, None], ch.ref_rotations[None], rotations)
        if self.cfg.retarget_steps <= 0:          # no fit: the mocap rotations, welded joints at the reference
            rms = np.sqrt(np.mean(np.sum((self._pose_world(ch, world[:, ch.root], init, translations)[:, sim_j]
                                          - world[:, sim_j]) ** 2, -1), -1))
            return world[:, ch.root].copy(), init, rms
        return retarget_frames(ch, world[:, sim_j], world[:, ch.root], init, offsets=translations,
                               max_steps=self.cfg.retarget_steps)

    def _pose_world(self, ch: Character, root_pos, rotations, translations) -> np.ndarray:
        """(F, J, 3) world joints of poses (root at ``root_pos``, joints above it identity), same FK."""
        from pomp_jax.motion.skeleton import fk_clip

        rot = np.array(rotations, np.float64, copy=True)
        q = rot[:, ch.root]
        for a in _ancestors(self.sk, ch.root):
            q = quat_mul(rot[:, a], q)
        rot[:, ch.root] = q
        rot[:, [j for j, k in enumerate(ch.kinds) if k == "above"]] = [1.0, 0.0, 0.0, 0.0]
        t = _root_translations(self.sk, ch.kinds, ch.root, translations, root_pos)
        return fk_clip(Clip(self.sk, rot, t, self.fps)).astype(np.float64)

    def ground_height(self, ch: Character, model, target_qpos: np.ndarray, contacts: np.ndarray | None = None,
                      quantile: float = 10.0, contact_quantile: float = 50.0,
                      terrain: Terrain | None = None) -> float:
        """Vertical shift (canonical y, m) that puts the feet on the ground: the ``contact_quantile``
        percentile, over frames with a foot contact (``contacts`` (F, K), prepare's), of the foot colliders'
        lowest point at the target poses above the terrain (``terrain``; None or flat: above y = 0); without
        contacts the ``quantile`` percentile over all frames."""
        feet = [i for i, c in zip(range(len(ch.colliders)), ch.spec.colliders) if c.shape == "foot"]
        gids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + ch.colliders[i]) for i in feet]
        if not gids:
            gids = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
        low = clearance(model, target_qpos, gids, terrain)
        if contacts is not None and np.any(contacts > 0.5):
            return float(np.percentile(low[np.any(np.asarray(contacts) > 0.5, axis=-1)], contact_quantile))
        return float(np.percentile(low, quantile))

    def track(self, model, pm: PoseMap, pd: NumpyPD, geoms, body_ids, target_qpos: np.ndarray,
              ref_world: np.ndarray):
        """PD tracking loop. target_qpos (F, nq); ref_world (F, K, 3) canonical world positions of the bodies
        ``body_ids``. Returns (qpos (F, nq), world impulses (F, C, 3) canonical N s, failed (F,) bool)."""
        F = target_qpos.shape[0]
        d = mujoco.MjData(model)
        frame_dt = 1.0 / self.fps
        dt = model.opt.timestep
        ref_vel = np.zeros((F, model.nv))
        for i in range(1, F):
            mujoco.mj_differentiatePos(model, ref_vel[i], frame_dt, target_qpos[i - 1], target_qpos[i])
        if F > 1:
            ref_vel[0] = ref_vel[1]

        def reset(i: int) -> None:
            mujoco.mj_resetData(model, d)
            d.qpos[:] = target_qpos[i]
            d.qvel[:] = ref_vel[i]
            mujoco.mj_forward(model, d)

        qpos = np.zeros((F, model.nq))
        imp = np.zeros((F, len(geoms), 3))
        failed = np.zeros(F, bool)
        reset(0)
        qpos[0] = d.qpos
        K = self.cfg.substeps
        for i in range(1, F):
            tq = target_qpos[i]
            tqs = (substep_targets(model, target_qpos[i - 1], tq, K, frame_dt) if self.cfg.interpolate_targets
                   else (tq,) * K)
            tv = ref_vel[i] if self.cfg.track_velocity else None
            acc = np.zeros((len(geoms), 3))
            for k in range(K):
                d.qfrc_applied[:] = pd(d.qpos, d.qvel, tqs[k], tv)
                mujoco.mj_step(model, d)
                if d.ncon:
                    acc += c_geom_contact_forces(model, d)[geoms]
            imp[i] = (acc * dt) @ C2M                       # MuJoCo world -> canonical world
            sim_world = d.xpos[body_ids] @ C2M
            dist = np.linalg.norm(sim_world - ref_world[i], axis=-1)
            if not np.all(np.isfinite(d.qpos)) or not np.all(dist <= self.cfg.fail_distance):
                failed[i] = True
                reset(i)
                imp[i] = 0.0
            qpos[i] = d.qpos
        if F > 1:
            imp[0] = imp[1]
        return qpos, imp, failed

    def targets(self, name: str, rotations: np.ndarray, translations: np.ndarray,
                contacts: np.ndarray | None = None, terrain: Terrain | None = None) -> "Targets":
        """Steps 1-4 of the module doc for one canonical clip (local rotations (F, J, 4), translations
        (F, J, 3), metres) on ``terrain`` (canonical world coordinates of the clip, e.g. its fitted patch
        from ``terrain_fit.placed_terrain``; None: the replayer's terrain, flat by default): the model, the
        PD, the target qpos (F, nq) placed on the ground and the mocap reference. Foot ``contacts`` (F, K)
        from prepare set the vertical placement of the motion."""
        from pomp_jax.motion.skeleton import fk_clip

        rotations = np.asarray(rotations, np.float64)
        translations = np.asarray(translations, np.float64)
        F = rotations.shape[0]
        if F < 2:
            raise PompInputError(f"clip {name!r} has {F} frame(s); simulate needs at least 2", field="frames")
        world = fk_clip(Clip(self.sk, rotations, translations, self.fps, name=name)).astype(np.float64)
        terrain = self.terrain if terrain is None else terrain
        ch, model, pm, pd, geoms = self.setup(translations[0], terrain)
        key = (name, self.cfg.retarget_steps)
        if self.cache is not None and key in self.cache:
            root_pos, rot, rms = self.cache[key]
        else:
            root_pos, rot, rms = self.retarget(ch, rotations, translations, world)
            if self.cache is not None:
                self.cache.clear()
                self.cache[key] = (root_pos, rot, rms)
        tq = poses_to_qpos_np(pm, root_pos, rot)
        # vertical placement on the terrain: shift the motion, not the (static) ground
        ground = self.ground_height(ch, model, tq, contacts, contact_quantile=self.cfg.ground_quantile,
                                    terrain=terrain)
        tq[:, 2] -= ground
        if self.cfg.lift_penetration:
            # a target that pushes a collider into the ground makes the contact solver launch the body:
            # lift such frames just enough (the mocap reference used for the errors is not changed)
            tq[:, 2] += np.maximum(0.0, -clearance(model, tq, geoms, terrain))
        sim_j = [j for j, k in enumerate(ch.kinds) if k != "above"]
        body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.sk.names[j]) for j in sim_j])
        ref = world[:, sim_j] - np.array([0.0, ground, 0.0])
        return Targets(ch, model, pm, pd, geoms, body_ids, sim_j, tq, ref, world, ground, rms, translations)

    def simulated_clip(self, t: "Targets", qpos: np.ndarray, name: str) -> Clip:
        """The canonical clip (skeleton units = metres) of simulated qpos (F, nq) placed by ``t``."""
        q = np.array(qpos, np.float64, copy=True)
        q[:, 2] += t.ground
        s_root, s_rot = qpos_to_poses_np(t.pm, q)
        trans = t.translations
        if len(trans) != len(q):           # a longer simulated episode: the clip's (constant) bone offsets
            trans = np.repeat(trans[:1], len(q), axis=0)
        s_trans = _root_translations(self.sk, t.ch.kinds, t.ch.root, trans, s_root)
        return Clip(self.sk, s_rot, s_trans, self.fps, name=name)

    def replay(self, name: str, rotations: np.ndarray, translations: np.ndarray, prepare_cfg,
               contacts: np.ndarray | None = None, terrain: Terrain | None = None) -> ClipResult:
        """Replay one canonical clip (``targets`` for the arguments) and return its slots and errors."""
        from pomp_jax.motion.dataset import clip_features
        from pomp_jax.motion.skeleton import fk_clip
        from pomp_jax.sim.contacts import impulses_in_root_frame

        t0 = time.perf_counter()
        t = self.targets(name, rotations, translations, contacts, terrain)
        qpos, imp_world, failed = self.track(t.model, t.pm, t.pd, t.geoms, t.body_ids, t.target_qpos, t.ref)
        sim_clip = self.simulated_clip(t, qpos, name)
        feats = clip_features(sim_clip, prepare_cfg)
        sim_world = fk_clip(sim_clip).astype(np.float64)
        err = np.linalg.norm(sim_world[:, t.sim_j] - t.world[:, t.sim_j], axis=-1)        # (F, K)
        yaw = feats["root_yaw"].astype(np.float64)
        impulses = impulses_in_root_frame(imp_world, yaw)
        slots = {"sim_positions": feats["positions"], "sim_velocities": feats["velocities"],
                 "impulses": impulses.astype(np.float32), "sim_failed": failed}
        F = qpos.shape[0]
        return ClipResult(name, slots, float(1000 * err.mean()), int(failed.sum()), float(1000 * t.rms.mean()),
                          character_mass(t.model), (1000 * err.mean(-1)).astype(np.float32),
                          (1000 * err.mean(0)).astype(np.float32), t.ground, F, time.perf_counter() - t0)


class Targets(NamedTuple):
    """What ``ClipReplayer.targets`` prepares for one clip (MuJoCo objects and canonical arrays)."""

    ch: Character
    model: mujoco.MjModel
    pm: PoseMap
    pd: NumpyPD
    geoms: np.ndarray            # (C,) collider geom ids
    body_ids: np.ndarray         # (K,) bodies of the simulated joints
    sim_j: list                  # (K,) skeleton indices of the simulated joints
    target_qpos: np.ndarray      # (F, nq) retargeted, placed on the ground (shifted by -ground)
    ref: np.ndarray              # (F, K, 3) mocap world joints in the shifted frame, metres
    world: np.ndarray            # (F, J, 3) mocap world joints, metres
    ground: float                # vertical shift applied to the motion (canonical y, m)
    rms: np.ndarray              # (F,) retargeting residual, metres
    translations: np.ndarray     # (F, J, 3) the clip's local translations


def _ancestors(sk: Skeleton, j: int) -> list[int]:
    out, a = [], sk.parents[j]
    while a >= 0:
        out.append(a)
        a = sk.parents[a]
    return out


def lowest_points(model: mujoco.MjModel, qpos: np.ndarray, geoms, data: mujoco.MjData | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Lowest point of the geoms ``geoms`` at each qpos (F, nq) (boxes, capsules, spheres): canonical
    height (F,) and the canonical (x, z) (F, 2) of the geom centre it belongs to. ``data``: a scratch
    ``MjData`` to compute the kinematics in (per-frame callers; default a new one)."""
    d = mujoco.MjData(model) if data is None else data
    g = np.asarray(geoms)
    size = model.geom_size[g]
    typ = model.geom_type[g]
    out = np.empty(len(qpos))
    xz = np.empty((len(qpos), 2))
    box = typ == mujoco.mjtGeom.mjGEOM_BOX
    cap = typ == mujoco.mjtGeom.mjGEOM_CAPSULE
    sph = typ == mujoco.mjtGeom.mjGEOM_SPHERE
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        R = d.geom_xmat[g].reshape(-1, 3, 3)
        z = d.geom_xpos[g, 2].copy()
        z[box] -= np.einsum("gk,gk->g", np.abs(R[box, 2, :]), size[box])
        z[cap] -= size[cap, 0] + np.abs(R[cap, 2, 2]) * size[cap, 1]
        z[sph] -= size[sph, 0]
        k = int(np.argmin(z))
        out[i] = z[k]
        xz[i] = d.geom_xpos[g[k], [1, 0]]          # MuJoCo (x, y, z) = canonical (z, x, y)
    return out, xz


def clearance(model: mujoco.MjModel, qpos: np.ndarray, geoms, terrain: Terrain | None = None,
              data: mujoco.MjData | None = None) -> np.ndarray:
    """(F,) height of the geoms' lowest point above the terrain (None or flat: above y = 0), metres."""
    low, xz = lowest_points(model, qpos, geoms, data)
    if terrain is None or terrain.flat:
        return low
    import jax.numpy as jnp

    from pomp_jax.sim.terrain import height_at

    return low - np.asarray(height_at(terrain, jnp.asarray(xz, jnp.float32)), np.float64)


# ------------------------------------------------------------------------------------------------------
# The dataset stage


def stage_ground_offset(stage: dict | None) -> float:
    """How far (m) the simulator's floor lay below the dataset's ground when a ``simulate`` stage replayed it
    (``pose.PoseMap.height_offset``, ``step.SimConfig.ground_offset``): the median over the stage's clips of
    ``-ground_m``, the shift that put each clip's foot colliders on the floor (flat-ground clips only when
    there are any; it varies by ~2 mm across Bandai-2's clips). 0.0 for a stage without clip records (no
    replay: the dataset's ground is the floor)."""
    clips = [c for c in (stage or {}).get("clips", {}).values() if isinstance(c, dict) and "ground_m" in c]
    flat = [c for c in clips if c.get("terrain", "flat") == "flat"]
    vals = [-float(c["ground_m"]) for c in (flat or clips)]
    return float(np.median(vals)) if vals else 0.0


def choose_reference_clip(ds, requested: str | None = None) -> str:
    """``requested``, else the first clip (sorted) labelled like a walk, else the first clip."""
    names = ds.clip_names()
    if not names:
        raise DatasetError("dataset has no clips", path=ds.path)
    if requested is not None:
        if requested not in names:
            raise PompInputError(f"reference clip {requested!r} is not in the dataset", field="reference_clip")
        return requested
    clips = ds.manifest["clips"]
    for n in names:
        if clips[n].get("labels", {}).get("content", "").lower().startswith("walk"):
            return n
    return names[0]


_WORKER: dict = {}


def clip_terrains(ds) -> tuple[dict[str, dict], list | None]:
    """(per-clip fitted terrain records of the ``terrain`` stage, the regenerated patch library) or
    ({}, None) when the dataset has no terrain stage (``pomp simulate`` then uses flat ground)."""
    from pomp_jax.sim.terrain_fit import terrain_library

    stage = ds.manifest.get("stages", {}).get("terrain")
    if not stage:
        return {}, None
    library = terrain_library()
    stored = [list(r) for r in stage.get("library", [])]
    if stored != [[p.id, p.kind, p.seed] for p in library]:
        raise DatasetError("the terrain stage was fitted with a different patch library than this version "
                           "generates; refit it (sim.terrain_fit.fit_dataset_terrain)",
                           path=ds.path / "manifest.json", field="stages.terrain.library")
    return dict(stage.get("clips", {})), library


def clip_terrain(record: dict | None, library: list | None) -> Terrain | None:
    """The world heightfield of a clip's fitted patch (None for flat ground or no record)."""
    from pomp_jax.sim.terrain_fit import TerrainFit, placed_terrain

    if not record or library is None or record.get("kind") == "flat":
        return None
    fit = TerrainFit(int(record["patch"]), record["kind"], int(record["seed"]), float(record["yaw"]),
                     tuple(float(v) for v in record["offset"]), float(record["rms_mm"]) / 1000.0, 0.0)
    return placed_terrain(fit, library)


def _worker_init(path: str, cfg: SimulateConfig, ref_clip: str) -> None:
    from pomp_jax.motion.dataset import PreparedDataset, PrepareConfig  # noqa: F401

    ds = PreparedDataset(path)
    ref = ds.clip(ref_clip, ["local_rotations"])["local_rotations"][0]
    terrains, library = clip_terrains(ds)
    _WORKER.update(ds=ds, rep=ClipReplayer(ds.skeleton(), ds.fps, ref, cfg), pcfg=_prepare_config(ds),
                   terrains=terrains, library=library)


def _worker_run(name: str) -> ClipResult:
    ds, rep = _WORKER["ds"], _WORKER["rep"]
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    terrain = clip_terrain(_WORKER["terrains"].get(name), _WORKER["library"])
    return rep.replay(name, a["local_rotations"], a["local_translations"], _WORKER["pcfg"], a["contacts"],
                      terrain=terrain)


def _prepare_config(ds):
    from pomp_jax.motion.dataset import PrepareConfig
    from pomp_jax.motion.features import FeatureConfig

    pc = dict(ds.manifest["prepare_config"])
    feats = FeatureConfig(**pc.pop("features", {}))
    pc["split"] = tuple(pc.get("split", (0.8, 0.1)))
    return PrepareConfig(**{k: v for k, v in pc.items() if k in PrepareConfig.__dataclass_fields__}, features=feats)


def _has_slots(ds, name: str) -> bool:
    rec = ds.manifest["clips"][name]
    try:
        with np.load(ds.path / rec["file"], allow_pickle=False) as z:
            return set(SLOTS) <= set(z.files)
    except (OSError, ValueError):
        return False


@dataclass
class SimulateSummary:
    written: int = 0
    skipped: int = 0
    failed_clips: list = field(default_factory=list)     # (name, error) of clips that raised
    results: list = field(default_factory=list)          # ClipResult of the clips written this run


def simulate_dataset(path: str | Path, cfg: SimulateConfig = SimulateConfig(), *, clips: list[str] | None = None,
                     split: str | None = None, limit: int | None = None, workers: int = 1,
                     progress: bool = True, flush_every: int = 10) -> SimulateSummary:
    """Replay the clips of a prepared dataset (all, a split, or ``clips``) and write their sim slots."""
    from pomp_jax.motion.dataset import PreparedDataset

    ds = PreparedDataset(path)
    names = clips if clips is not None else ds.clip_names(split)
    # perturbed episodes (``perturb_replay``) are simulated motion already and carry their own slots
    names = [n for n in names if ds.manifest["clips"][n].get("origin") != "perturb"]
    if limit is not None:
        names = names[: int(limit)]
    ref_clip = choose_reference_clip(ds, cfg.reference_clip)
    h = config_hash(replace(cfg, reference_clip=ref_clip), ds.fps)
    stage = dict(ds.manifest.get("stages", {}).get("simulate", {}))
    done = dict(stage.get("clips", {})) if stage.get("hash") in (None, h) else {}
    summary = SimulateSummary()
    terrains, _ = clip_terrains(ds)

    def terrain_of(n: str) -> str:
        t = terrains.get(n)
        return "flat" if not t else f"{t['kind']}:{t['patch']}:{t['yaw']}:{t['offset']}"

    todo = []
    for n in names:
        rec = done.get(n, {})
        if rec.get("hash") == h and rec.get("terrain", "flat") == terrain_of(n) and _has_slots(ds, n):
            summary.skipped += 1
        else:
            todo.append(n)

    def record() -> None:
        ok = [r for r in done.values() if "mpjpe_mm" in r]
        frames = sum(r["frames"] for r in ok)
        info = {"hash": h, "config": json.loads(json.dumps(asdict(replace(cfg, reference_clip=ref_clip)),
                                                             default=str)),
                "fps": ds.fps, "gains": [list(g) for g in cfg.pd.gains],
                "character_mass_kg": float(np.mean([r["mass"] for r in ok])) if ok else None,
                "clips_done": len(ok), "frames": frames,
                "failed_frames": int(sum(r["failures"] for r in ok)),
                "clip_success_rate": float(np.mean([r["failures"] == 0 for r in ok])) if ok else None,
                "mpjpe_mm": float(sum(r["mpjpe_mm"] * r["frames"] for r in ok) / max(frames, 1)),
                "errors": {n: e for n, e in summary.failed_clips}, "clips": done}
        ds.record_stage("simulate", info)

    def handle(res: ClipResult) -> None:
        ds.write_arrays(res.name, res.slots)
        done[res.name] = {"hash": h, "frames": res.frames, "mpjpe_mm": round(res.mpjpe_mm, 3),
                          "failures": res.failures, "retarget_rms_mm": round(res.retarget_rms_mm, 3),
                          "mass": round(res.mass, 3), "ground_m": round(res.ground, 4), "terrain": terrain_of(res.name),
                          "seconds": round(res.seconds, 2)}
        res.slots = {}
        summary.results.append(res)
        summary.written += 1
        if summary.written % flush_every == 0:
            record()

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc="simulate", unit="clip")
    try:
        if workers <= 1 or len(todo) <= 1:
            _worker_init(str(ds.path), cfg, ref_clip)
            for n in todo:
                try:
                    handle(_worker_run(n))
                except (PompInputError, ValueError, FloatingPointError) as e:
                    summary.failed_clips.append((n, str(e)))
                if bar:
                    bar.update()
        else:
            import multiprocessing as mp
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                     initargs=(str(ds.path), cfg, ref_clip)) as ex:
                futs = {n: ex.submit(_worker_run, n) for n in todo}
                for n, f in futs.items():
                    try:
                        handle(f.result())
                    except (PompInputError, ValueError, FloatingPointError) as e:
                        summary.failed_clips.append((n, str(e)))
                    if bar:
                        bar.update()
    finally:
        if bar:
            bar.close()
        if todo:
            record()
    return summary


# ------------------------------------------------------------------------------------------------------
# CLI hooks (wired by pomp_jax/cli.py)


def add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="prepared dataset folder (pomp prepare)")
    parser.add_argument("--limit", type=int, default=None, help="replay only the first N clips (sorted names)")
    parser.add_argument("--split", choices=("train", "val", "test"), default=None, help="only this split")
    parser.add_argument("--root-bound", type=float, default=SimulateConfig.root_bound,
                        help="residual root force/torque limit in body weights (0: fully physical; "
                             "default %(default)s)")
    parser.add_argument("--substeps", type=int, default=SimulateConfig.substeps,
                        help="physics steps per animation frame (default %(default)s)")
    parser.add_argument("--retarget-steps", type=int, default=SimulateConfig.retarget_steps,
                        help="LM steps per frame of retargeting (0: use the mocap rotations as they are)")
    parser.add_argument("--workers", type=int, default=1, help="processes replaying clips (default 1)")
    parser.add_argument("--perturb", metavar="CONFIG", default=None,
                        help="instead of the plain replay, run the perturbed episodes (bumps, pulls, falls, get-ups) "
                             "of this JSON config and add them as extra clips (see docs/physics.md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_simulate(args: argparse.Namespace) -> int:
    if args.root_bound < 0 or not math.isfinite(args.root_bound):
        raise PompInputError(f"--root-bound must be >= 0, got {args.root_bound}", field="root_bound")
    if args.substeps < 1:
        raise PompInputError(f"--substeps must be >= 1, got {args.substeps}", field="substeps")
    cfg = SimulateConfig(root_bound=args.root_bound, substeps=args.substeps,
                         retarget_steps=max(0, args.retarget_steps))
    if getattr(args, "perturb", None):
        from pomp_jax.sim.perturb_replay import cmd_perturb

        return cmd_perturb(args, cfg)
    s = simulate_dataset(args.dataset, cfg, split=args.split, limit=args.limit, workers=max(1, args.workers),
                         progress=not args.no_progress)
    frames = sum(r.frames for r in s.results)
    fails = sum(r.failures for r in s.results)
    mp = sum(r.mpjpe_mm * r.frames for r in s.results) / max(frames, 1)
    print(f"simulated {s.written} clips ({frames} frames; {fails} failed frames; MPJPE {mp:.1f} mm), "
          f"skipped {s.skipped}, errors {len(s.failed_clips)}")
    for n, e in s.failed_clips[:10]:
        print(f"  {n}: {e}")
    return 0 if not s.failed_clips else 1

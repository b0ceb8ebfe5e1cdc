"""Replay of one mocap clip through C MuJoCo: retargeting, placement on the terrain, PD tracking.

Per clip (``runner.CRunner``: C MuJoCo on the same MJCF as MJX, float64, the controller's NumPy path):

1. mocap world joint positions from the clip's canonical local rotations/translations
   (``motion.skeleton.fk_clip``);
2. a character for the clip's bone lengths (``build_character``; the reference pose is frame 0 of one
   dataset-wide standing clip, so every clip gets the same joint frames);
3. retargeting (``retarget.retarget_frames``: optimistix LM per frame, warm-started from the mocap rotations
   with welded joints at their reference);
4. tracking of the retargeted poses (``substeps`` physics steps per animation frame) on the clip's terrain (a
   plane for flat ground): by default the predictive-sampling MPC of ``sim.mpc`` over the PD's set points
   (``track_mpc``: no root force at bound 0); with ``controller = "pd"`` the PD with a residual root
   force/torque bounded by ``root_bound`` body weights. Frame 0 starts at the reference pose and velocity. With
   ``fit_feet`` the clip model's foot boxes are first refitted to the placed (and lifted) targets' stance frames
   (``foot_fit``);
5. a frame whose simulated joints are more than ``fail_distance`` (0.5 m, as PHC) from the reference (any
   joint) is a tracking failure: the character is reset to the reference pose and velocity of that frame
   and the frame is flagged in ``sim_failed``, so one failure does not poison the rest of the clip.

Slots (``ClipResult.slots``, ``features.LATER_SLOTS``): ``sim_positions`` / ``sim_velocities`` (F, J, 3): the
simulated character's joints through the same skeleton FK and root frame definition as ``prepare``'s
``positions`` / ``velocities``; ``impulses`` (F, C, 3): contact impulse per collider summed over the frame's
substeps (N s), rotated into that root frame (heading only); ``sim_failed`` (F,) bool. Frame 0's impulses
repeat frame 1's. ``external_wrench`` (F, K, 3) float32: the external wrench on the root in every physics step
(``wrench.wrench_array``: |F| / (m g), |tau| / (m g x 1 m), push flag; a frame that failed and was reset
included; frame 0 is not stepped: zeros, not counted). ``ClipResult.wrench`` holds the same values of frames
1..F-1 (``wrench.Wrench``, (F - 1, K) fields), ``ClipResult.external_wrench`` their summary
(``wrench.external_wrench_summary``).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.motion.dataset import clip_features
from pomp_jax.motion.features import foot_joints
from pomp_jax.motion.rotations import quat_mul
from pomp_jax.motion.skeleton import ancestors, fk_clip
from pomp_jax.motion.types import Clip, Skeleton
from pomp_jax.sim.character import C2M, Character, build_character, character_mass, foot_colliders
from pomp_jax.sim.clearance import clearance
from pomp_jax.sim.contacts import impulses_in_root_frame
from pomp_jax.sim.controller import SetPoint
from pomp_jax.sim.foot_fit import fit_foot_colliders
from pomp_jax.sim import mpc_mjx
from pomp_jax.sim.mpc import MPCConfig, plant_pd, track_mpc
from pomp_jax.sim.pd_batch import batch_torques
from pomp_jax.sim.pd import PDConfig, root_bounded_pd
from pomp_jax.sim.pose import PoseMap, poses_to_qpos_np, qpos_to_poses_np
from pomp_jax.sim.retarget import retarget_frames
from pomp_jax.sim.runner import CRunner
from pomp_jax.sim.scene import SceneConfig, build_model
from pomp_jax.sim.step import SimConfig, sim_meta
from pomp_jax.sim.terrain import Terrain, ground_fn
from pomp_jax.sim.wrench import Wrench, wrench_array, wrench_summary

VERSION = 4          # bumped when the stored slots change for the same config (4: on a terrain, the sim_* slots'
#                      root frame stands on the surface under the root, features.root_frame_origin)


CONTROLLERS = ("pd", "mpc")
ENGINES = ("c", "mjx")
MJX_BUCKET = 60       # frames: an MJX replay pads each clip to a multiple of this (one compilation per length)


@dataclass(frozen=True)
class SimulateConfig:
    """Replay options; the defaults are ``pomp simulate``'s: the sampling MPC (``sim.mpc``, its compliant plant)
    at ``root_bound`` 0 on refitted feet, so no external force acts on the character (issue 19; about 0.1-0.15 s a
    frame on one core here). ``root_bound``: residual root force limit in body weights (N = b m g) and torque
    limit b m g h (N m, h = stature); 0 = fully physical, > 0 an ablation assist. ``fail_distance`` metres (any
    joint). ``fit_feet``: refit each clip model's foot boxes to the clip's stance frames
    (``ClipReplayer.fit_feet``; the closed loop's character keeps the built feet). ``controller``: ``"mpc"``
    (predictive sampling over the PD's set-point offsets with ``mpc``'s parameters) or ``"pd"`` (the package PD,
    ``controller.Controller``, through the C runner, with the bounded residual: ``ASSISTED_PD``). ``engine``: the
    MPC's rollouts in C MuJoCo (``"c"``, ``mpc.track_mpc``; the fastest here on a CPU) or on MJX (``"mjx"``,
    ``mpc_mjx.track``: jitted, for a GPU); the same planner either way, not the same random draws."""

    substeps: int = 4
    root_bound: float = 0.0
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
    fit_feet: bool = True                 # refit the clip model's foot boxes to its stance frames (foot_fit)
    controller: str = "mpc"               # "mpc": sim.mpc's sampling MPC over the PD's set points (~0.1 s a
                                          # frame on one core); "pd": the PD (+ the bounded root residual)
    mpc: MPCConfig = field(default_factory=MPCConfig)     # the MPC's parameters (controller "mpc")
    engine: str = "c"                     # the MPC's rollouts: "c" (C MuJoCo) or "mjx" (MJX, jitted)

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise PompInputError(f"SimulateConfig.controller must be one of {CONTROLLERS}, got {self.controller!r}",
                                 field="controller")
        if self.engine not in ENGINES:
            raise PompInputError(f"SimulateConfig.engine must be one of {ENGINES}, got {self.engine!r}",
                                 field="engine")
        if self.engine != "c" and self.controller != "mpc":
            raise PompInputError(f"engine {self.engine!r} is the MPC's; the PD replay runs C MuJoCo only",
                                 field="engine")
        if self.engine != "c" and self.root_bound > 0:
            raise PompInputError("the MJX MPC has no root assist: use root_bound 0 or engine 'c'", field="engine")
        if not isinstance(self.mpc, MPCConfig):
            raise PompInputError(f"SimulateConfig.mpc must be an MPCConfig, got {type(self.mpc).__name__}",
                                 field="mpc")


ASSISTED_PD = SimulateConfig(root_bound=1.0, fit_feet=False, controller="pd")
"""The replay before the MPC became the default: the PD with the residual root force and torque bounded at one body
weight, the built feet (the ablation; the perturbed episodes' controller, ``pomp simulate --perturb``; its config hash
is the one datasets replayed before the change carry, so they resume)."""


def config_hash(cfg: SimulateConfig, fps: float) -> str:
    """Short hash of everything that changes the stored slots."""
    rec = {"version": VERSION, "fps": fps, **asdict(cfg)}
    if not rec["fit_feet"]:
        del rec["fit_feet"]           # off: the hash of the configs made before the option existed
    if rec["engine"] == "c":
        del rec["engine"]             # C MuJoCo: the hash of the configs made before the MJX engine existed
    if rec["controller"] == "pd":
        del rec["controller"], rec["mpc"]      # the PD: the hash of the configs made before the MPC existed
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:16]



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
    wrench: Wrench | None = None       # (F - 1, K) per field: external wrench on the root per physics step
    external_wrench: dict | None = None   # its summary (wrench.external_wrench_summary)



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
        """(character, model, pose map, C runner, collider geom ids) for bone lengths ``offsets`` (J, 3) on
        ``terrain`` (None: the replayer's own terrain; a flat one is a plane)."""
        cfg = self.cfg
        terrain = self.terrain if terrain is None else terrain
        ch = build_character(self.sk.replace(offsets=np.asarray(offsets, np.float64)),
                             ref_rotations=self.ref_rotations)
        scene = SceneConfig(timestep=1.0 / (self.fps * cfg.substeps), iterations=cfg.iterations,
                            ls_iterations=cfg.ls_iterations)
        model = build_model(ch, terrain, scene)
        runner = self.make_runner(ch, model, cfg.root_bound)
        return ch, model, runner.meta.pose_map, runner, np.asarray(runner.meta.collider_geoms)

    def make_runner(self, ch: Character, model: mujoco.MjModel, root_bound: float) -> CRunner:
        """The C runner (one character, no fault reset) of this config on ``model`` with the residual root
        bound ``root_bound`` body weights (sets the model's joint damping when the config integrates damping
        in the model). Its set point moves over the substeps (``interpolate_targets``) and tracks the
        targets' velocity (``track_velocity``: every dof). With the MPC its gains are the plant's
        (``mpc.plant_pd``: compliant legs)."""
        cfg = self.cfg
        gains = plant_pd(cfg.pd, cfg.mpc) if cfg.controller == "mpc" else cfg.pd
        pd = root_bounded_pd(gains, character_mass(model), ch.height, root_bound)
        sim_cfg = SimConfig(fps=self.fps, substeps=cfg.substeps, pd=pd, iterations=cfg.iterations,
                            ls_iterations=cfg.ls_iterations, pull_gain_scales=())
        meta, kp, kd = sim_meta(ch, model, sim_cfg)
        setpoint = SetPoint(track_velocity="all" if cfg.track_velocity else "none",
                            interpolate_targets=cfg.interpolate_targets)
        return CRunner(meta, kp, kd, 1, setpoint=setpoint, faults=None)

    def retarget(self, ch: Character, rotations: np.ndarray, translations: np.ndarray, world: np.ndarray):
        """Retargeted (root_pos (F, 3), rotations (F, J, 4), rms (F,)) from mocap FK ``world`` (F, J, 3)."""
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
        rot = np.array(rotations, np.float64, copy=True)
        q = rot[:, ch.root]
        for a in ancestors(self.sk.parents, ch.root):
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
        gids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) for n in foot_colliders(ch)]
        if not gids:
            gids = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
        low = clearance(model, target_qpos, gids, terrain)
        if contacts is not None and np.any(contacts > 0.5):
            return float(np.percentile(low[np.any(np.asarray(contacts) > 0.5, axis=-1)], contact_quantile))
        return float(np.percentile(low, quantile))

    def track(self, runner: CRunner, body_ids, target_qpos: np.ndarray, ref_world: np.ndarray):
        """PD tracking loop (module doc, steps 4-5). target_qpos (F, nq); ref_world (F, K, 3) canonical world
        positions of the bodies ``body_ids``. Returns (qpos (F, nq), world impulses (F, C, 3) canonical N s,
        failed (F,) bool, the external wrench on the root of frames 1..F-1 (``Wrench``, (F - 1, K) fields))."""
        model = runner.meta.mj_model
        F = target_qpos.shape[0]
        frame_dt = 1.0 / self.fps
        ref_vel = np.zeros((F, model.nv))
        for i in range(1, F):
            mujoco.mj_differentiatePos(model, ref_vel[i], frame_dt, target_qpos[i - 1], target_qpos[i])
        if F > 1:
            ref_vel[0] = ref_vel[1]

        def reset(i: int):
            # the reference pose and velocity of frame i; the next frame's set points start from its target
            return runner.reset_qpos(target_qpos[i:i + 1], ref_vel[i:i + 1], prev_targets=target_qpos[i:i + 1])

        qpos = np.zeros((F, model.nq))
        imp = np.zeros((F, len(runner.meta.collider_geoms), 3))
        failed = np.zeros(F, bool)
        wrench = []
        st = reset(0)
        d = st.sims[0].data
        qpos[0] = d.qpos
        for i in range(1, F):
            st, imp_i, bad = runner.step_qpos(st, target_qpos[i:i + 1])
            imp[i] = imp_i[0]
            wrench.append(st.sims[0].wrench)
            sim_world = d.xpos[body_ids] @ C2M
            dist = np.linalg.norm(sim_world - ref_world[i], axis=-1)
            if bad[0] or not np.all(dist <= self.cfg.fail_distance):
                failed[i] = True
                st = reset(i)
                imp[i] = 0.0
            qpos[i] = d.qpos
        if F > 1:
            imp[0] = imp[1]
        k = runner.controller.substeps
        wr = (Wrench(*(np.stack(a) for a in zip(*wrench))) if wrench
              else Wrench(np.zeros((0, k)), np.zeros((0, k)), np.zeros((0, k), bool)))
        return qpos, imp, failed, wr

    def track_mpc(self, t: "Targets"):
        """``track``'s loop with the sampling MPC (``mpc.track_mpc``, ``cfg.mpc``) on the clip's model ``t``: the
        PD's gains and kd of ``t.runner``; the package's residual root force (``t.runner``'s controller, bounded
        by ``root_bound``) only when the bound is > 0, else the root gets exactly 0. Returns ``track``'s 4
        values."""
        ctrl = t.runner.controller
        root = None
        if ctrl.pd.root_force_limit > 0 or ctrl.pd.root_torque_limit > 0:
            def root(q, v, sp, vref):
                b = q.shape[0]
                return batch_torques(ctrl, q, v, np.broadcast_to(sp, (b, sp.shape[0])),
                                     np.broadcast_to(vref, (b, vref.shape[0])))[:, 0:6]
        if self.cfg.engine == "mjx":
            out = mpc_mjx.track(t.model, np.asarray(ctrl.kp, np.float64), t.target_qpos[None], t.ref[None],
                                t.body_ids, t.geoms, self.fps, self.cfg.substeps, self.cfg.fail_distance,
                                self.cfg.mpc, bucket=MJX_BUCKET)
            return (out.qpos[0].astype(np.float64), out.impulses[0].astype(np.float64), out.failed[0],
                    Wrench(*(np.asarray(a[0]) for a in out.wrench)))
        qpos, imp, failed, wr, _ = track_mpc(t.model, np.asarray(ctrl.kp, np.float64), t.target_qpos, t.ref,
                                             t.body_ids, t.geoms, self.fps, self.cfg.substeps,
                                             self.cfg.fail_distance, self.cfg.mpc, root)
        return qpos, imp, failed, wr

    def targets(self, name: str, rotations: np.ndarray, translations: np.ndarray,
                contacts: np.ndarray | None = None, terrain: Terrain | None = None) -> "Targets":
        """Steps 1-4 of the module doc for one canonical clip (local rotations (F, J, 4), translations
        (F, J, 3), metres) on ``terrain`` (canonical world coordinates of the clip, e.g. its fitted patch
        from ``terrain_fit.placed_terrain``; None: the replayer's terrain, flat by default): the model, the
        PD, the target qpos (F, nq) placed on the ground and the mocap reference. Foot ``contacts`` (F, K)
        from prepare set the vertical placement of the motion."""
        rotations = np.asarray(rotations, np.float64)
        translations = np.asarray(translations, np.float64)
        F = rotations.shape[0]
        if F < 2:
            raise PompInputError(f"clip {name!r} has {F} frame(s); simulate needs at least 2", field="frames")
        world = fk_clip(Clip(self.sk, rotations, translations, self.fps, name=name)).astype(np.float64)
        terrain = self.terrain if terrain is None else terrain
        ch, model, pm, runner, geoms = self.setup(translations[0], terrain)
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
        foot_fit = None
        if self.cfg.fit_feet and contacts is not None:
            # after the lift (of the built colliders): lifting again for the refitted boxes raised the run
            # frames they let sink by millimetres, and tracked worse (docs/physics.md)
            foot_fit = self.fit_feet(ch, model, tq, contacts, terrain)
        sim_j = [j for j, k in enumerate(ch.kinds) if k != "above"]
        body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.sk.names[j]) for j in sim_j])
        ref = world[:, sim_j] - np.array([0.0, ground, 0.0])
        return Targets(ch, model, pm, runner, geoms, body_ids, sim_j, tq, ref, world, ground, rms, translations,
                       foot_fit)

    def fit_feet(self, ch: Character, model: mujoco.MjModel, target_qpos: np.ndarray, contacts: np.ndarray,
                 terrain: Terrain | None = None) -> dict[str, dict[str, float]]:
        """Refit ``model``'s foot colliders (in place, ``foot_fit.fit_foot_colliders``) to the stance frames of
        the placed targets (F, nq): a collider's stance is the ``contacts`` (F, K) column of the foot joint
        (``features.foot_joints``, prepare's columns) its body is named after; a collider on another body is
        kept. Returns {collider: {"tilt_deg", "shift_mm", "stance_frames"}}."""
        feet = foot_joints(self.sk)
        if np.shape(contacts)[-1] != len(feet):
            raise PompInputError(f"fit_feet: contacts have {np.shape(contacts)[-1]} columns, the skeleton "
                                 f"{len(feet)} foot joints", field="contacts")
        column = {self.sk.names[j]: k for k, j in enumerate(feet)}
        names, geoms, cols = [], [], []
        for n in foot_colliders(ch):
            g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n)
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) if g >= 0 else None
            if body in column:
                names.append(n)
                geoms.append(g)
                cols.append(column[body])
        fit = fit_foot_colliders(model, target_qpos, contacts, geoms, cols, terrain)
        return {n: fit[g] for n, g in zip(names, geoms) if g in fit}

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
        t0 = time.perf_counter()
        t = self.targets(name, rotations, translations, contacts, terrain)
        if self.cfg.controller == "mpc":
            qpos, imp_world, failed, wrench = self.track_mpc(t)
        else:
            qpos, imp_world, failed, wrench = self.track(t.runner, t.body_ids, t.target_qpos, t.ref)
        sim_clip = self.simulated_clip(t, qpos, name)
        ground = ground_fn(self.terrain if terrain is None else terrain)     # the root frame on the terrain
        feats = clip_features(sim_clip, prepare_cfg, ground=ground)
        sim_world = fk_clip(sim_clip).astype(np.float64)
        err = np.linalg.norm(sim_world[:, t.sim_j] - t.world[:, t.sim_j], axis=-1)        # (F, K)
        yaw = feats["root_yaw"].astype(np.float64)
        impulses = impulses_in_root_frame(imp_world, yaw)
        slots = {"sim_positions": feats["positions"], "sim_velocities": feats["velocities"],
                 "impulses": impulses.astype(np.float32), "sim_failed": failed,
                 "external_wrench": np.concatenate([np.zeros((1,) + wrench.force.shape[1:] + (3,), np.float32),
                                                    wrench_array(wrench)])}
        F = qpos.shape[0]
        return ClipResult(name, slots, float(1000 * err.mean()), int(failed.sum()), float(1000 * t.rms.mean()),
                          character_mass(t.model), (1000 * err.mean(-1)).astype(np.float32),
                          (1000 * err.mean(0)).astype(np.float32), t.ground, F, time.perf_counter() - t0,
                          wrench, wrench_summary(wrench))



class Targets(NamedTuple):
    """What ``ClipReplayer.targets`` prepares for one clip (MuJoCo objects and canonical arrays)."""

    ch: Character
    model: mujoco.MjModel
    pm: PoseMap
    runner: CRunner              # one character on ``model``, the replay's root bound and set point
    geoms: np.ndarray            # (C,) collider geom ids
    body_ids: np.ndarray         # (K,) bodies of the simulated joints
    sim_j: list                  # (K,) skeleton indices of the simulated joints
    target_qpos: np.ndarray      # (F, nq) retargeted, placed on the ground (shifted by -ground)
    ref: np.ndarray              # (F, K, 3) mocap world joints in the shifted frame, metres
    world: np.ndarray            # (F, J, 3) mocap world joints, metres
    ground: float                # vertical shift applied to the motion (canonical y, m)
    rms: np.ndarray              # (F,) retargeting residual, metres
    translations: np.ndarray     # (F, J, 3) the clip's local translations
    foot_fit: dict | None = None  # ``ClipReplayer.fit_feet``'s record when ``SimulateConfig.fit_feet`` refitted



__all__ = ["ASSISTED_PD", "CONTROLLERS", "ENGINES", "MJX_BUCKET", "SimulateConfig", "config_hash", "ClipResult", "ClipReplayer", "Targets",
           "VERSION"]

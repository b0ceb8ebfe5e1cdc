"""What ``pomp eval`` measures (docs/metrics.md) and ``evaluate``, which generates and measures.

Metrics over the frames after ``warmup_s`` (the rest-pose start is a transient) and before the clip's end:
MANN foot skating (m/s), jerk (m/s^3 at 30 fps), penetration and floating of the foot joints against the terrain, the collider
penetration of the simulated character's foot colliders dressed on the poses, FMD of 1 s windows embedded by
the ``pomp fmd-encoder`` network against the split's real windows, the root path error against the clip
(m), with dynamics the tracking of the kinematic target by the simulated body (MPJPE mm, PHC success) and
the number of simulator resets and the external wrench on the root (``external_wrench``, over every physics
step of the clips' frames, the start included; null for a model without a simulator), the runtime per frame
and the parameter count. The same foot metrics and jerk on the
split's mocap are the ``mocap`` reference row (and on ``pomp simulate``'s replay the ``replay`` row). The result
records its rollout setting (``generators.rollout_setting``), the code state (``provenance.code_state``) and the
sha256 of every model file read.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import jax.numpy as jnp
import numpy as np

from pomp_jax.checkpoint import file_sha256
from pomp_jax.errors import PompInputError
from pomp_jax.eval import metrics as M
from pomp_jax.eval.clips import (
    ClipBatch,
    clip_controls,
    clip_rotations,
    foot_rest_heights,
    metric_mask,
    replay_world,
    recorded_clips,
    select_eval_clips,
)
from pomp_jax.eval.config import EvalConfig
from pomp_jax.eval.fmd_encoder import (
    dataset_windows,
    embed_in_batches,
    load_encoder,
    predict,
    root_frame_features,
    window_frames,
)
from pomp_jax.eval.generators import (
    Generator,
    dataset_character,
    dataset_ground_offset,
    load_generator,
    make_terrain_for,
    rollout_setting,
)
from pomp_jax.eval.metrics import collider_metrics
from pomp_jax.eval.rollouts import run_generation
from pomp_jax.motion.canonical import root_joint
from pomp_jax.motion.features import FeatureConfig, across_pairs, facing_directions, foot_joints, left_right_pairs
from pomp_jax.motion.prepared import PreparedDataset
from pomp_jax.motion.skeleton import ancestors
from pomp_jax.provenance import code_state
from pomp_jax.sim.character import foot_colliders
from pomp_jax.sim.clearance import foot_collider_clearance
from pomp_jax.sim.terrain import height_at
from pomp_jax.sim.wrench import wrench_summary


# ------------------------------------------------------------------------------------------ foot joints
def _feet_terrain(terrain, feet_xyz: np.ndarray) -> np.ndarray | None:
    """Terrain height (B, F, n_feet) under each foot, or None on flat ground."""
    if terrain is None or terrain.flat:
        return None
    return np.asarray(height_at(terrain, jnp.asarray(feet_xyz[..., [0, 2]])), np.float32)


def foot_metrics(world: np.ndarray, mask: np.ndarray, fps: float, feet: list[int], foot_rest: np.ndarray,
                 heel: np.ndarray, terrain=None, penetration_tolerance: float = 0.01,
                 floating_tolerance: float = 0.05) -> dict[str, float]:
    """Foot skating (m/s), penetration (ratio, mean/max depth m) and floating (ratio) of (B, F, J, 3) world
    positions over the ``mask`` (B, F) frames; per-clip values averaged over clips. Heights are measured
    above each foot joint's standing height ``foot_rest`` (n_feet,), over the terrain when given; H = 3.3 cm
    for heels/ankles (``heel`` True), 2.5 cm for toes. Floating: a foot slower than 0.6 m/s horizontally
    (the dataset's contact speed) more than ``floating_tolerance`` above its standing height."""
    fp = np.asarray(world, np.float32)[:, :, feet]
    th = _feet_terrain(terrain, fp)
    thr = np.where(heel, M.HEEL_HEIGHT_THRESHOLD, M.TOE_HEIGHT_THRESHOLD).astype(np.float32)
    off = np.asarray(foot_rest, np.float32)
    skate = M.foot_skating_batch(fp, fps, mask=mask, terrain_height=th, height_threshold=thr,
                                 foot_height_offset=off)
    pen = M.penetration_batch(fp, mask=mask, terrain_height=th, tolerance=penetration_tolerance,
                              foot_height_offset=off)
    speed = np.zeros(fp.shape[:3], np.float32)
    speed[:, 1:] = np.linalg.norm(np.diff(fp[..., [0, 2]], axis=1), axis=-1) * fps
    speed[:, 0] = speed[:, 1]
    planted = speed < FeatureConfig().contact_speed_mps
    flo = M.floating_batch(fp, planted, mask=mask, terrain_height=th, tolerance=floating_tolerance,
                           foot_height_offset=off)
    return {"foot_skating": float(np.mean(skate)), "penetration": float(np.mean(pen.ratio)),
            "penetration_mean_depth_m": float(np.mean(pen.mean_depth)),
            "penetration_max_depth_m": float(np.max(pen.max_depth)), "floating": float(np.mean(flo))}


# ------------------------------------------------------------------------------------------ foot colliders
def collider_penetration(models, ds, root: np.ndarray, rotations: np.ndarray, mask: np.ndarray, terrain=None,
                         tolerance: float = 0.01, log=print) -> dict:
    """``collider_metrics`` of poses root (B, F, 3) / rotations (B, F, J, 4) dressed in the simulated
    character's foot colliders: the loop's simulator's character and floor (``models.sim``), else the
    dataset's character (``dataset_character``) on the replay's floor (``dataset_ground_offset``). A character
    without foot colliders gets None values (logged). Adds ``collider_ground_offset_m``."""
    if models.sim is not None:
        character, offset = models.sim.meta.character, models.sim.meta.pose_map.height_offset
    else:
        character, offset = dataset_character(ds), dataset_ground_offset(ds)
    out = {"collider_ground_offset_m": float(offset)}
    if not foot_colliders(character):
        log(f"no foot collider among {list(character.colliders)}: collider penetration not measured")
        return {**out, "collider_penetration": None, "collider_penetration_mean_depth_m": None}
    clear = foot_collider_clearance(character, offset, root, rotations, terrain)
    return {**out, **collider_metrics(clear, mask, tolerance)}


# --------------------------------------------------------------------------------------------------- jerk
def jerk_metric(world: np.ndarray, mask: np.ndarray, fps: float, skeleton) -> float | None:
    """Mean jerk (m/s^3) of world positions (B, F, J, 3) over the ``mask`` (B, F) frames, subsampled to 30 fps
    (``metrics.jerk_batch``), per clip then averaged; the joints above the root joint (static parents such as
    Bandai's ``joint_Root``) left out. None when ``fps`` is not a whole multiple of 30."""
    try:
        M.jerk_stride(fps)
    except PompInputError:
        return None
    above = set(ancestors(skeleton.parents, root_joint(skeleton)))
    joints = np.array([j not in above for j in range(skeleton.num_joints)])
    return float(np.mean(np.asarray(M.jerk_batch(jnp.asarray(world, jnp.float32), fps, mask=jnp.asarray(mask),
                                                 joint_mask=jnp.asarray(joints)))))


def falls(world: np.ndarray, batch: ClipBatch, mask: np.ndarray, root: int, terrain=None) -> dict:
    """``metrics.fall_summary`` of (B, F, J, 3) world positions over the ``mask`` frames: the root's height
    above the terrain under it against the standing height, the median root height of the clips' own mocap
    (``batch.world``, on its flat ground) over the same frames."""
    root_xyz = np.asarray(world, np.float32)[:, :, root]
    ground = 0.0 if terrain is None or terrain.flat else np.asarray(
        height_at(terrain, jnp.asarray(root_xyz[..., [0, 2]])), np.float32)
    standing = float(np.median(np.asarray(batch.world)[:, :, root, 1][np.asarray(mask, bool)]))
    return M.fall_summary(root_xyz[..., 1] - ground, standing, mask)


def model_files(gen: Generator, fmd_path=None) -> dict:
    """{role: {"path", "sha256"}} of the model files a result was made with (kinematic checkpoint, aligned
    PAE, FMD encoder; None when not used)."""
    paths = dict(gen.files or {"kinematic": None}, fmd_encoder=None if fmd_path is None else str(fmd_path))
    return {k: None if v is None else {"path": str(v), "sha256": file_sha256(v)} for k, v in paths.items()}


# ---------------------------------------------------------------------------------------------------- FMD
def motion_windows(world: np.ndarray, mask: np.ndarray, fps: float, root: int, pairs, window: int,
                   stride: int, smoothing_s: float, joints: tuple[int, ...] | list[int] | None = None,
                   index: bool = False):
    """FMD encoder windows (N, window, 6 J') of generated world positions (B, F, J, 3): the dataset's
    root-frame positions / velocities (facing smoothed as in ``features.motion_features``) of the ``joints``
    (all when None or empty; the encoder's ``cfg.joints``), windows every ``stride`` frames lying wholly
    inside ``mask``. ``index``: also (N, 2) int, each window's character and first frame."""
    out, where = [], []
    for i, (w, m) in enumerate(zip(np.asarray(world, np.float64), np.asarray(mask, bool))):
        idx = np.flatnonzero(m)
        if len(idx) < window:
            continue
        a, b = idx[0], idx[-1] + 1
        gp = w[a:b]
        facing = facing_directions(gp, list(pairs), fps, smoothing_s)
        feats = root_frame_features(gp, np.arctan2(facing[:, 0], facing[:, 2]), fps, root)
        if joints:
            n_j = gp.shape[1]
            cols = (3 * np.asarray(joints)[:, None] + np.arange(3)).reshape(-1)
            feats = feats[:, np.concatenate([cols, 3 * n_j + cols])]
        starts = np.arange(0, len(gp) - window + 1, stride)
        out.append(feats[starts[:, None] + np.arange(window)[None]])
        where.append(np.stack([np.full(len(starts), i), a + starts], axis=1))
    if not out:
        empty = np.zeros((0, window, (len(joints) if joints else world.shape[2]) * 6), np.float32)
        return (empty, np.zeros((0, 2), int)) if index else empty
    win = np.concatenate(out).astype(np.float32)
    return (win, np.concatenate(where)) if index else win


@dataclass
class FMDScorer:
    """A loaded FMD encoder with the real windows' features of a split (``real`` (N, embed_dim)) cached;
    window / stride in frames."""

    params: dict
    cfg: object
    window: int
    stride: int
    real: np.ndarray
    path: str
    joints: tuple[int, ...] = ()

    def embed(self, windows: np.ndarray) -> np.ndarray:
        return np.asarray(embed_in_batches(self.params, self.cfg, jnp.asarray(windows)))

    def score(self, windows: np.ndarray) -> float | None:
        if len(windows) < 2:
            return None
        return float(M.fmd(jnp.asarray(self.embed(windows)), jnp.asarray(self.real)))

    def predict_style(self, windows: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(predict(self.params, self.cfg, jnp.asarray(windows[i:i + 256])))
                               for i in range(0, len(windows), 256)])


def load_fmd_scorer(path, ds, split: str, stride_seconds: float = 0.25) -> FMDScorer:
    """The encoder of ``pomp fmd-encoder`` and the features of ``split``'s real windows (its recorded clips,
    ``clips.recorded_clips``)."""
    params, ecfg, _ = load_encoder(path)
    n_j = len(ds.skeleton().names)
    if ecfg.joints and max(ecfg.joints) >= n_j:
        raise PompInputError(f"encoder reads joints {list(ecfg.joints)}, the dataset's skeleton has {n_j}",
                             path=path, field="fmd_encoder_config.joints")
    real, _ = dataset_windows(ds, split, seconds=ecfg.window_seconds, stride_seconds=stride_seconds,
                              joints=ecfg.joints or None, names=recorded_clips(ds, split))
    if real.shape[2] != ecfg.in_dim:
        raise PompInputError(f"encoder expects {ecfg.in_dim} features per frame, dataset windows have "
                             f"{real.shape[2]}", path=path)
    feats = np.asarray(embed_in_batches(params, ecfg, jnp.asarray(real)))
    return FMDScorer(params, ecfg, window_frames(ds.fps, ecfg.window_seconds),
                     max(1, int(round(stride_seconds * ds.fps))), feats, str(path), tuple(ecfg.joints))


# ------------------------------------------------------------------------------------------------ evaluate
def _fmd_entries(res: dict, scorer: FMDScorer, ds, out, batch: ClipBatch, mask: np.ndarray,
                 replayed: np.ndarray | None) -> None:
    """FMD of the generated windows and of the reference rows' (``evaluate``), written into ``res``."""
    sk = ds.skeleton()
    pairs = across_pairs(sk, batch.world[0], left_right_pairs(list(sk.names)))
    smooth = float(ds.manifest["prepare_config"].get("features", {}).get(
        "facing_smoothing_s", FeatureConfig().facing_smoothing_s))

    def windows(world, index: bool = False):
        return motion_windows(world, mask, batch.fps, root_joint(sk), pairs, scorer.window, scorer.stride, smooth,
                              scorer.joints, index=index)
    win, where = windows(out.positions, index=True)
    asked = np.asarray(batch.controls.gait)[where[:, 0], where[:, 1]]             # (N, n_gait) at each window's start
    res["_window_content"] = (np.where(asked.any(-1), asked.argmax(-1), -1) if asked.shape[-1]
                              else np.full(len(win), -1))
    res["fmd"] = scorer.score(win)
    res["fmd_windows"] = int(len(win))
    res["fmd_encoder"] = scorer.path
    res["_windows_mocap"] = windows(batch.world)
    res["fmd_mocap"] = scorer.score(res["_windows_mocap"])
    if replayed is not None:
        res["_windows_replay"] = windows(replayed)
        res["fmd_replay"] = scorer.score(res["_windows_replay"])
    res["_windows"] = win


def evaluate(checkpoint_path, dataset, cfg: EvalConfig = EvalConfig(), *, fmd_encoder=None, pae_path=None,
             scorer: FMDScorer | None = None, generator: Generator | None = None, log=print) -> dict:
    """Everything ``pomp eval`` reports, as a dict (module doc); entries starting with "_" are arrays
    (``_windows``: the generated FMD windows, ``_windows_mocap`` / ``_windows_replay`` those of the reference
    rows, ``_rollout``: the Rollout, ``_mask``: the metric frames) left out by ``report.jsonable``.
    ``generator``: a loaded model to reuse (same terrain, dynamics and phase settings as ``cfg``), so that
    repeated evaluations (e.g. one per style label) share its compilation."""
    ds = dataset if hasattr(dataset, "clip_names") else PreparedDataset(dataset)
    terrain = make_terrain_for(cfg)
    names = select_eval_clips(ds, cfg.split, cfg.characters)
    rest = foot_rest_heights(ds, names)
    t0 = time.perf_counter()
    gen = generator or load_generator(checkpoint_path, ds, cfg, pae_path=pae_path, terrain=terrain, foot_rest=rest)
    terrain = gen.models.terrain
    load_s = time.perf_counter() - t0
    lay = gen.models.config.layout
    batch = clip_controls(ds, names, cfg.frames, cfg, lay)
    log(f"{gen.kind}: {len(names)} {cfg.split} clips x {batch.mask.shape[1]} frames at {ds.fps:g} fps, dynamics "
        f"{'on' if cfg.use_dynamics else 'off'}, phase module "
        f"{'on' if gen.models.config.use_phase_module else 'off'}, terrain {cfg.terrain}")
    out, timing = run_generation(gen, batch, cfg)
    mask = metric_mask(batch, cfg.warmup_s)
    sk = ds.skeleton()
    feet = foot_joints(sk)
    heel = np.array([not any(k in sk.names[j].lower() for k in ("toe",)) for j in feet])
    fm = dict(fps=batch.fps, feet=feet, foot_rest=rest, heel=heel, terrain=terrain,
              penetration_tolerance=cfg.penetration_tolerance, floating_tolerance=cfg.floating_tolerance)
    res: dict = {"model": gen.kind, "checkpoint": str(checkpoint_path), "dataset": str(ds.path),
                 "config": asdict(cfg), "clips": len(names), "frames": int(batch.mask.shape[1]),
                 "metric_frames": int(mask.sum()), "fps": batch.fps, "n_params": gen.n_params,
                 "training_seed": (gen.meta.get("train_config") or {}).get("seed"),
                 "use_dynamics": bool(gen.models.config.use_dynamics),
                 "use_phase_module": bool(gen.models.config.use_phase_module),
                 "pairs": gen.meta.get("pairs"), "pfnn_phase": gen.pfnn_phase,
                 "rollout_setting": rollout_setting(gen, cfg), "code": code_state(), "load_s": load_s, **timing}
    res.update(foot_metrics(out.positions, mask, **fm))
    res["jerk"] = jerk_metric(out.positions, mask, batch.fps, sk)
    res["falls"] = falls(out.positions, batch, mask, root_joint(sk), terrain)
    err = np.linalg.norm(out.root_pos - batch.root, axis=-1)
    res["root_path_error_m"] = float(np.sum(err * mask) / max(mask.sum(), 1))
    if gen.models.config.use_dynamics:
        sim_j = np.array([k != "above" for k in gen.models.sim.meta.character.kinds])
        ts = M.tracking_summary(jnp.asarray(out.positions), jnp.asarray(out.target), mask=jnp.asarray(mask),
                                joint_mask=jnp.asarray(sim_j))
        res.update({"success_rate": ts["success_rate"], "mpjpe_mm": ts["mpjpe_mm"],
                    "mpjpe_success_mm": ts["mpjpe_success_mm"], "resets": int(np.sum(out.failed & mask))})
    res["external_wrench"] = None if out.wrench is None else wrench_summary(out.wrench, batch.mask)
    ref = foot_metrics(batch.world, mask, **fm)
    ref["jerk"] = jerk_metric(batch.world, mask, batch.fps, sk)
    ref["falls"] = falls(batch.world, batch, mask, root_joint(sk), None)
    # foot colliders of the simulated character, dressed on every model's poses (and on the mocap's)
    col = dict(mask=mask, terrain=terrain, tolerance=cfg.penetration_tolerance)
    res.update(collider_penetration(gen.models, ds, out.pose_root, out.pose_rotations, log=log, **col))
    mocap_col = collider_penetration(gen.models, ds, batch.world[:, :, root_joint(sk)], clip_rotations(ds, batch),
                                     log=lambda *_: None, **col)
    mocap_col.pop("collider_ground_offset_m")
    ref.update(mocap_col)
    res["mocap"] = ref
    replayed = replay_world(ds, batch)
    if replayed is not None:
        res["replay"] = dict(foot_metrics(replayed, mask, **fm), jerk=jerk_metric(replayed, mask, batch.fps, sk))
    if scorer is None and fmd_encoder is not None:
        scorer = load_fmd_scorer(fmd_encoder, ds, cfg.split, cfg.stride_seconds)
    if scorer is not None:
        _fmd_entries(res, scorer, ds, out, batch, mask, replayed)
    res["model_files"] = model_files(gen, None if scorer is None else scorer.path)
    res["_rollout"] = out
    res["_mask"] = mask
    return res


__all__ = ["foot_metrics", "collider_penetration", "falls",
           "jerk_metric", "model_files", "motion_windows", "FMDScorer", "load_fmd_scorer", "evaluate"]

"""Controls and references from a split's clips (docs/metrics.md).

For each evaluated clip (``select_eval_clips``: evenly spread, one character each) the desired velocity at
frame t is the root's mean horizontal velocity over the next ``horizon_s`` seconds, the desired facing the
clip's heading ``horizon_s`` ahead, and the gait / style one-hots are the clip's labels. The clip's root path
is moved to start at the origin (controls are velocities, so this changes nothing but makes the terrain the
same for every character).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pomp_jax.controls import Controls
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.eval.config import EvalConfig
from pomp_jax.kinematic.data import select_clips
from pomp_jax.motion.features import foot_joints, root_frame_to_world

MAX_FRAMES = 600


@dataclass
class ClipBatch:
    """Controls and references of B clips padded to F frames. controls: ``controls.Controls`` (B, F, ...);
    mask (B, F) frames inside the clip; root (B, F, 2) the clip's root path (m) moved to start at the origin;
    yaw0 (B,) initial heading (rad); names; world (B, F, J, 3) the clip's world joint positions (m), moved
    likewise; fps."""

    names: list[str]
    controls: object
    mask: np.ndarray
    root: np.ndarray
    yaw0: np.ndarray
    world: np.ndarray
    fps: float


# Clips a stage made from others (manifest ``origin``): terrain variants (``pomp terrain``) and perturbed
# episodes (``pomp simulate --perturb``). They train the model; evaluation compares with recorded motion.
MADE_ORIGINS = ("terrain", "perturb")


def recorded_clips(ds, split: str | None) -> list[str]:
    """The clips of ``split`` that are recorded motion (not of ``MADE_ORIGINS``), sorted."""
    return [n for n in ds.clip_names(split) if ds.manifest["clips"][n].get("origin") not in MADE_ORIGINS]


def select_eval_clips(ds, split: str, characters: int | None, min_frames: int = 2) -> list[str]:
    """Evenly spread recorded clips (``recorded_clips``) of ``split`` (``kinematic.data.select_clips``) at
    least ``min_frames`` long: their controls drive the generators, their motion is the reference."""
    names = [n for n in recorded_clips(ds, split) if int(ds.manifest["clips"][n]["frames"]) >= min_frames]
    if not names:
        raise DatasetError(f"no recorded clip of split {split!r} with at least {min_frames} frames", path=ds.path)
    return select_clips(names, characters)


def foot_rest_heights(ds, names: list[str]) -> np.ndarray:
    """Standing height (m) of each foot joint (n_feet,): the median over ``names`` of the clip's 5th
    percentile of the joint's height (the rest height ``features.motion_features`` uses for contacts)."""
    feet = foot_joints(ds.skeleton())
    per = []
    for n in names:
        c = ds.clip(n, ["positions"])
        per.append(np.percentile(np.asarray(c["positions"])[:, feet, 1], 5, axis=0))
    return np.median(np.asarray(per), axis=0)


def clip_world_positions(clip: dict) -> np.ndarray:
    """World joint positions (F, J, 3) from a prepared clip's root-frame ``positions``, ``root_position``,
    ``root_yaw`` and ``ground_height`` when it has one (``features.root_frame_to_world``)."""
    return root_frame_to_world(clip["positions"], clip["root_position"], clip["root_yaw"],
                               clip.get("ground_height"))


def replay_world(ds, batch: ClipBatch) -> np.ndarray | None:
    """World joint positions (B, F, J, 3) of ``pomp simulate``'s replay of each clip of ``batch`` (the
    dataset's ``sim_positions`` slot: the simulator tracking the mocap), laid on the mocap's root path and
    heading and moved / padded as ``batch.world``; None when a clip has no replay."""
    b, f = batch.mask.shape
    out = np.zeros_like(batch.world)
    for i, name in enumerate(batch.names):
        if "sim_positions" not in ds.array_names(name):
            return None
        c = ds.clip(name, ["sim_positions", "root_position", "root_yaw"], optional=("ground_height",))
        w = clip_world_positions({**c, "positions": c["sim_positions"]})
        rp = np.asarray(c["root_position"], np.float64)[0]
        w[..., 0] -= rp[0]
        w[..., 2] -= rp[2]
        a = np.minimum(np.arange(f), len(w) - 1)
        out[i] = w[a]
    return out


def clip_rotations(ds, batch: ClipBatch) -> np.ndarray:
    """Local joint rotations (B, F, J, 4) of the clips of ``batch`` (the dataset's ``local_rotations``),
    padded as ``batch.world``: with the root joint's world position in ``batch.world`` they are the mocap's
    Poses."""
    b, f = batch.mask.shape
    out = None
    for i, name in enumerate(batch.names):
        r = np.asarray(ds.clip(name, ["local_rotations"])["local_rotations"], np.float64)
        if out is None:
            out = np.zeros((b, f) + r.shape[1:])
        out[i] = r[np.minimum(np.arange(f), len(r) - 1)]
    return out


def clip_controls(ds, names: list[str], frames: int | None, cfg: EvalConfig, layout) -> ClipBatch:
    """Controls of each clip (module doc), padded to ``frames`` (None: longest clip, capped at 600)."""
    fps = float(ds.fps)
    clips = [ds.clip(n, ["positions", "root_position", "root_yaw", "content", "style"], optional=("ground_height",))
             for n in names]
    lens = [len(c["root_yaw"]) for c in clips]
    f = min(max(lens), MAX_FRAMES) if frames is None else int(frames)
    hz = max(1, int(round(cfg.horizon_s * fps)))
    b = len(names)
    for what, forced, n in (("content", cfg.content, layout.n_gait), ("style", cfg.style, layout.n_style)):
        if forced is not None and not 0 <= forced < n:
            raise PompInputError(f"{what}={forced}: the model has {n} {what} labels", field=what)
    vel = np.zeros((b, f, 2), np.float32)
    fac = np.zeros((b, f, 2), np.float32)
    gait = np.zeros((b, f, layout.n_gait), np.float32)
    style = np.zeros((b, f, layout.n_style), np.float32)
    mask = np.zeros((b, f), bool)
    root = np.zeros((b, f, 2), np.float32)
    world = np.zeros((b, f, layout.num_joints, 3), np.float32)
    yaw0 = np.zeros(b, np.float32)
    for i, c in enumerate(clips):
        n = min(lens[i], f)
        rp = np.asarray(c["root_position"], np.float64)[:, [0, 2]]
        yaw = np.asarray(c["root_yaw"], np.float64)
        t = np.arange(f)
        a = np.minimum(t, lens[i] - 1)
        ahead = np.minimum(a + hz, lens[i] - 1)
        dt = np.maximum(ahead - a, 1) / fps
        v = (rp[ahead] - rp[a]) / dt[:, None]
        v[t >= lens[i] - 1] = 0.0
        vel[i] = v
        fac[i] = np.stack([np.sin(yaw[ahead]), np.cos(yaw[ahead])], axis=-1)
        content, sty = np.asarray(c["content"])[a], np.asarray(c["style"])[a]
        if layout.n_gait:
            if cfg.content is not None:
                gait[i, :, cfg.content] = 1.0
            else:
                ok = content >= 0
                gait[i, np.flatnonzero(ok), content[ok]] = 1.0
        if layout.n_style:
            if cfg.style is not None:
                style[i, :, cfg.style] = 1.0
            else:
                ok = sty >= 0
                style[i, np.flatnonzero(ok), sty[ok]] = 1.0
        mask[i, :n] = True
        root[i] = rp[a] - rp[0]
        w = clip_world_positions(c)
        w[..., 0] -= rp[0, 0]
        w[..., 2] -= rp[0, 1]
        world[i] = w[a]
        yaw0[i] = yaw[0]
    return ClipBatch(list(names), Controls(vel, fac, gait, style), mask, root, yaw0, world, fps)


def metric_mask(batch: ClipBatch, warmup_s: float) -> np.ndarray:
    """(B, F) frames the metrics read: inside the clip and after the first ``warmup_s`` seconds."""
    m = batch.mask.copy()
    m[:, : int(round(warmup_s * batch.fps))] = False
    return m


__all__ = ["ClipBatch", "MADE_ORIGINS", "recorded_clips", "select_eval_clips", "foot_rest_heights",
           "clip_world_positions", "replay_world", "clip_rotations", "clip_controls", "metric_mask"]

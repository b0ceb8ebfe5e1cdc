"""Files of a closed-loop rollout: a BVH of the simulated motion and a JSON of its metrics.

BVH. A simulated pose (``sim.pose.Pose``: local rotations of every skeleton joint, canonical world position
of the simulated root joint) becomes one BVH frame on the dataset's skeleton: the local rotations as they
are, and the translation of joint 0 chosen so that forward kinematics with the skeleton's offsets puts the
simulated root where the simulator put it (joints above the simulated root carry identity rotations, so
this is the one translation that does it). Lengths are metres, Y up, +Z forward (Blender's BVH importer
reads that with its defaults: forward -Z, up Y; scale 1). FK of the written file reproduces the loop's
``sim_positions`` (tested in ``tests/test_render_outputs.py``).

Metrics (per character and averaged over characters), on the simulated world joint positions:

- ``foot_skating_mps``: MANN foot skating (``eval.metrics.foot_skating``) on the toe and ankle joints of
  the character's foot colliders; each joint's standing height above the ground is subtracted
  (``foot_height_offset``), thresholds 2.5 cm (toes) and 3.3 cm (ankles, heel proxy); heights are above
  the terrain under the joint.
- ``penetration``: ``eval.metrics.penetration`` on the same joints (ratio of frames with a joint more than
  1 cm below its standing height above the surface, mean and max depth, metres).
- ``collider_penetration_ratio``: the simulated character's foot colliders (boxes dressed on the poses,
  ``sim.clearance.foot_collider_clearance``) against the terrain: share of frames with some foot collider more
  than 1 cm below the surface, and ``collider_penetration_mean_depth_m`` of those samples (``add_collider_penetration``;
  beside the foot-joint measure above, which reads the skeleton's joints, not the colliders that touch the ground).
- falls: ``failed_frames`` (frames the simulator was reset by ``sim.faults``) and ``fallen_frames`` /
  ``fell``: frames where the root joint is lower than ``FALL_FRACTION`` (0.5) of its standing height
  above the terrain under it; ``first_fall_frame`` (or null).
- ``external_wrench``: the external wrench on the root in every physics step (``sim.wrench``: mean, 95th
  percentile and share above 5 % of |F| / (m g) and |tau| / (m g x 1 m), the steps of a user's push apart),
  over all characters and per character; null without dynamics (no simulator, so no wrench to report).
- timing: ``frames_per_second`` (simulated character frames per wall second, compile excluded),
  ``realtime_factor`` (that over the animation fps), the compile seconds when given.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.eval import metrics as M
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.skeleton import fk_clip
from pomp_jax.motion.types import Clip, Skeleton
from pomp_jax.sim.character import foot_colliders as foot_colliders_of
from pomp_jax.sim.clearance import foot_collider_clearance
from pomp_jax.sim.colliders import character_spec
from pomp_jax.sim.wrench import Wrench, wrench_summary
from pomp_jax.sim.terrain import height_at

FALL_FRACTION = M.FALL_FRACTION
TOE_H, ANKLE_H = 0.025, 0.033


# ------------------------------------------------------------------------------------------------- BVH
def world_positions(skeleton: Skeleton, root: int, root_pos: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """World joint positions (F, J, 3) of poses as the loop defines them (FK with the skeleton's offsets,
    then shifted so joint ``root`` is at root_pos (F, 3)); float64 NumPy FK (``fk_clip``)."""
    rot = np.asarray(rotations, np.float64)
    offs = np.asarray(skeleton.offsets, np.float64)
    trans = np.broadcast_to(offs, rot.shape[:-1] + (3,))
    gp = fk_clip(Clip(skeleton, rot, trans, 1.0)).astype(np.float64)
    return gp - gp[:, root:root + 1] + np.asarray(root_pos, np.float64)[:, None]


def motion_clip(skeleton: Skeleton, root: int, root_pos: np.ndarray, rotations: np.ndarray, fps: float,
                name: str = "pomp_demo") -> Clip:
    """A ``Clip`` of simulated poses: root_pos (F, 3) canonical world position of joint ``root`` (metres),
    rotations (F, J, 4) local quaternions (w, x, y, z). Joint 0's translation places ``root`` at root_pos."""
    j = skeleton.num_joints
    rot = np.asarray(rotations, np.float64)
    check_shape("rotations", rot, (None, j, 4))
    rp = np.asarray(root_pos, np.float64)
    check_shape("root_pos", rp, (rot.shape[0], 3))
    if not (np.isfinite(rot).all() and np.isfinite(rp).all()):
        raise PompInputError("simulated poses contain NaN or inf", field="rotations")
    rot = rot / np.linalg.norm(rot, axis=-1, keepdims=True)
    offs = np.asarray(skeleton.offsets, np.float64)
    trans = np.broadcast_to(offs, rot.shape[:-1] + (3,)).copy()
    gp = fk_clip(Clip(skeleton, rot, trans, float(fps))).astype(np.float64)
    trans[:, 0] = offs[0] + rp - gp[:, root]
    return Clip(skeleton, rot, trans, float(fps), name=name)


def with_end_sites(skeleton: Skeleton, fraction: float = 0.5) -> Skeleton:
    """The skeleton with an End Site on every leaf joint that has none (``fraction`` of the leaf's own
    offset, continuing the bone; 5 cm up where that is zero), so BVH importers give leaf bones a length."""
    have = {p for p, _ in skeleton.end_sites}
    parents = set(skeleton.parents)
    extra = []
    for j in range(skeleton.num_joints):
        if j not in parents and j not in have:
            o = np.asarray(skeleton.offsets[j], np.float64) * fraction
            if np.linalg.norm(o) < 1e-6:
                o = np.array([0.0, 0.05, 0.0])
            extra.append((j, tuple(float(v) for v in o)))
    return skeleton.replace(end_sites=tuple(skeleton.end_sites) + tuple(extra)) if extra else skeleton


def write_motion_bvh(path, skeleton: Skeleton, root: int, root_pos: np.ndarray, rotations: np.ndarray,
                     fps: float, name: str | None = None) -> Path:
    """Write the simulated motion (see ``motion_clip``) as BVH: position + rotation channels on joint 0,
    rotations on the others; returns the path."""

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clip = motion_clip(with_end_sites(skeleton), root, root_pos, rotations, fps, name or path.stem)
    rot_zyx = ("Zrotation", "Yrotation", "Xrotation")
    channels = [("Xposition", "Yposition", "Zposition") + rot_zyx] + [rot_zyx] * (skeleton.num_joints - 1)
    return write_bvh(path, clip, channels=channels)


# --------------------------------------------------------------------------------------------- metrics
def foot_joints(skeleton: Skeleton) -> tuple[list[int], list[int]]:
    """(toe joints, ankle joints) of the character's foot colliders (``sim.colliders.character_spec``)."""

    spec = character_spec(skeleton)
    toes, ankles = [], []
    for c in spec.colliders:
        if c.shape == "foot":
            toes += [skeleton.index(n) for n in c.to]
            ankles += [skeleton.index(n) for n in c.frm]
    if not toes:
        raise PompInputError("the character has no foot colliders; cannot measure foot skating",
                             field="skeleton")
    return sorted(set(toes)), sorted(set(ankles) - set(toes))


def path_following(root_xz: np.ndarray, path: np.ndarray, desired_xz: np.ndarray | None = None) -> dict:
    """How well one character follows a polyline: root_xz (F, 2) its root's canonical (x, z) per frame (m),
    path (W, 2) the waypoints, desired_xz (F, 2) optional: where the controls wanted it at each frame.

    Returns {"progress_m": arc length of the path point nearest the final root position, "path_length_m",
    "cross_track_mean_m" / "cross_track_max_m": distance from the root to the nearest point of the path
    over the frames, "lag_mean_m": mean distance to the desired position (when given)}.
    """
    xz = np.asarray(root_xz, np.float64)
    w = np.asarray(path, np.float64)
    check_shape("root_xz", xz, (None, 2))
    check_shape("path", w, (None, 2))
    if len(w) < 2:
        raise PompInputError("the path needs at least 2 waypoints", field="path")
    a, b = w[:-1], w[1:]
    seg = b - a
    seg_len = np.linalg.norm(seg, axis=-1)
    start_s = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    t = np.clip(np.einsum("fsk,sk->fs", xz[:, None] - a[None], seg) / np.maximum(seg_len ** 2, 1e-12), 0.0, 1.0)
    near = a[None] + t[..., None] * seg[None]                                     # (F, S, 2)
    dist = np.linalg.norm(xz[:, None] - near, axis=-1)                            # (F, S)
    k = dist.argmin(axis=1)
    cross = dist[np.arange(len(xz)), k]
    out = {"progress_m": float(start_s[k[-1]] + t[-1, k[-1]] * seg_len[k[-1]]),
           "path_length_m": float(seg_len.sum()),
           "cross_track_mean_m": float(cross.mean()), "cross_track_max_m": float(cross.max())}
    if desired_xz is not None:
        d = np.asarray(desired_xz, np.float64)
        check_shape("desired_xz", d, (len(xz), 2))
        out["lag_mean_m"] = float(np.linalg.norm(xz - d, axis=-1).mean())
    return out


def rollout_metrics(positions: np.ndarray, failed: np.ndarray, skeleton: Skeleton, root: int, fps: float, *,
                    standing: np.ndarray, terrain=None, seconds: float | None = None,
                    compile_seconds: float | None = None, wrench: Wrench | None = None) -> dict:
    """Metrics of B simulated characters (module doc).

    positions (B, F, J, 3) world joint positions (metres); failed (B, F) bool; standing (J, 3) the standing
    (rest) pose's world joint positions on flat ground y = 0 (gives each joint's standing height); terrain:
    ``sim.terrain.Terrain`` or None (flat y = 0); seconds: wall time of the rollout (compile excluded);
    wrench: the external wrench on the root per physics step (``sim.wrench.Wrench``, (B, F, K) fields; None:
    no simulator, reported as null).
    """


    pos = np.asarray(positions, np.float32)
    check_shape("positions", pos, (None, None, skeleton.num_joints, 3))
    b, f = pos.shape[:2]
    fl = np.asarray(failed, bool)
    check_shape("failed", fl, (b, f))
    stand = np.asarray(standing, np.float64)
    toes, ankles = foot_joints(skeleton)
    feet = toes + ankles
    ground_y = stand[feet, 1].min()          # the lowest foot joint (not, e.g., a static root joint on the floor)
    # each foot joint's height above the ground when that foot stands: the lower of the left / right
    # joints of the same kind in the standing pose (a reference pose taken from a clip may have one foot off
    # the ground; its height would otherwise read as penetration whenever that foot is planted)
    offset = np.concatenate([np.full(len(toes), stand[toes, 1].min() - ground_y),
                             np.full(len(ankles), stand[ankles, 1].min() - ground_y)]).astype(np.float32)
    thresh = np.array([TOE_H] * len(toes) + [ANKLE_H] * len(ankles), np.float32)
    if terrain is None:
        ground = np.zeros(pos.shape[:3], np.float32)
    else:
        ground = np.asarray(height_at(terrain, jnp.asarray(pos[..., [0, 2]])), np.float32)
    fp = jnp.asarray(pos[:, :, feet])
    th = jnp.asarray(ground[:, :, feet])
    skate = np.asarray(M.foot_skating_batch(fp, fps, terrain_height=th, height_threshold=jnp.asarray(thresh),
                                            foot_height_offset=jnp.asarray(offset)))
    pen = M.penetration_batch(fp, terrain_height=th, foot_height_offset=jnp.asarray(offset))
    root_h = pos[:, :, root, 1] - ground[:, :, root]
    stand_h = float(stand[root, 1] - ground_y)
    falls = M.fall_summary(root_h, stand_h)
    chars = []
    for i in range(b):
        chars.append({
            "foot_skating_mps": float(skate[i]),
            "penetration_ratio": float(pen.ratio[i]), "penetration_mean_depth_m": float(pen.mean_depth[i]),
            "penetration_max_depth_m": float(pen.max_depth[i]),
            "failed_frames": int(fl[i].sum()), "fallen_frames": falls["fallen_frames"][i],
            "fell": falls["first_fall_frame"][i] is not None, "first_fall_frame": falls["first_fall_frame"][i],
            "min_root_height_m": float(root_h[i].min()),
            "distance_travelled_m": float(np.linalg.norm(pos[i, -1, root, [0, 2]] - pos[i, 0, root, [0, 2]])),
            "external_wrench": None if wrench is None else wrench_summary(Wrench(*(np.asarray(a)[i] for a in wrench))),
        })
    mean = {k: float(np.mean([c[k] for c in chars])) for k in
            ("foot_skating_mps", "penetration_ratio", "penetration_mean_depth_m", "penetration_max_depth_m",
             "failed_frames", "fallen_frames", "min_root_height_m", "distance_travelled_m")}
    out = {"characters": b, "frames": f, "fps": float(fps), "mean": mean, "falls": int(sum(c["fell"] for c in chars)),
           "per_character": chars, "external_wrench": None if wrench is None else wrench_summary(wrench),
           "definitions": {"feet": [skeleton.names[j] for j in feet], "root": skeleton.names[root],
                           "standing_root_height_m": stand_h, "fall_fraction": FALL_FRACTION,
                           "skating_thresholds_m": thresh.tolist(), "penetration_tolerance_m": 0.01}}
    if seconds is not None and seconds > 0:
        out["rollout_seconds"] = float(seconds)
        out["frames_per_second"] = float(b * f / seconds)
        out["frames_per_second_per_character"] = float(f / seconds)
        out["realtime_factor"] = float(f / seconds / fps)
    if compile_seconds is not None:
        out["compile_seconds"] = float(compile_seconds)
    return out


def add_collider_penetration(metrics: dict, character, ground_offset: float, root_pos: np.ndarray,
                             rotations: np.ndarray, terrain=None, tolerance: float = 0.01) -> dict:
    """Add the foot colliders' penetration (module doc) of B characters' poses root_pos (B, F, 3) / rotations
    (B, F, J, 4) (canonical, as the loop returns them; ``ground_offset`` the simulator floor's offset, m) to the
    ``rollout_metrics`` dict ``metrics`` (per character and mean); returns it."""
    clear = foot_collider_clearance(character, ground_offset, root_pos, rotations, terrain)      # (B, F, n)
    check_shape("collider clearance", clear, (len(metrics["per_character"]), metrics["frames"], None))
    for i, c in enumerate(metrics["per_character"]):
        m = M.collider_metrics(clear[i:i + 1], np.ones((1, clear.shape[1]), bool), tolerance)
        c["collider_penetration_ratio"] = m["collider_penetration"]
        c["collider_penetration_mean_depth_m"] = m["collider_penetration_mean_depth_m"]
    for k in ("collider_penetration_ratio", "collider_penetration_mean_depth_m"):
        metrics["mean"][k] = float(np.mean([c[k] for c in metrics["per_character"]]))
    metrics["definitions"]["collider_penetration_tolerance_m"] = tolerance
    metrics["definitions"]["foot_colliders"] = list(foot_colliders_of(character))
    return metrics


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def write_metrics_json(path, metrics: dict) -> Path:
    """Write ``metrics`` as JSON (non-finite numbers become null); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(metrics), indent=2) + "\n")
    return path


__all__ = ["path_following", "world_positions", "motion_clip", "with_end_sites", "write_motion_bvh", "foot_joints", "rollout_metrics",
           "add_collider_penetration", "write_metrics_json",
           "FALL_FRACTION"]

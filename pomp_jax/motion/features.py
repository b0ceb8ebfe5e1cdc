"""The paper's per-frame motion variables (section 3.1 "Motion Representation") for any skeleton.

For a canonical clip (metres, Y up, forward +Z; flat ground at y = 0 unless a terrain is given) this computes,
for every frame i:

- the **character root frame** of frame i: the root joint (hips) projected on the ground (the terrain's
  height under the root, ``ground``; y = 0 on flat ground, PFNN's convention), and the facing direction,
  the horizontal normal of the "across" vector between the left and right hips and shoulders (PFNN, Holden
  et al. 2017), smoothed with a Gaussian of ``facing_smoothing_s`` seconds;
- joint positions q_i and velocities qdot_i (finite differences, m/s) in that root frame;
- local joint rotations as 6D (Zhou et al. 2019), the root joint's expressed relative to the root frame
  (the PD controller's target needs rotations; see docs/model.md for this addition to the paper's list);
- root transformation d_i = (v_x, v_z, yaw rate): root velocity from i-1 to i in the root frame of i-1 (m/s),
  and the heading rate (rad/s);
- the trajectory window: L + 1 = 13 samples centred on i, one every 1/6 s, of root positions (x, z) and
  facing directions (x, z) in the root frame of i; samples past a clip edge are clamped to the edge frame and
  ``window_valid`` says whether the whole window lies inside the clip;
- foot contacts from height and horizontal-speed thresholds;
- content (gait) and style labels are clip-level strings in the manifest; ``PreparedDataset`` turns them into
  per-frame ids over the dataset's sorted vocabulary (one-hot vectors are built from those).

Slots that later stages fill (names fixed here so nothing slices by magic numbers): ``terrain_heights``
(3 x 13, written as flat ground by ``prepare``), ``impulses`` and ``sim_*`` (``pomp simulate``), and
``phase_*`` (``pomp phase``).

Everything here is host-side numpy (float64 math, float32 storage); the closed loop assembles the same
variables from simulator state with the JAX functions of ``pomp_jax.loop``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from pomp_jax.motion import rotations as R
from pomp_jax.motion.canonical import mirror_pairs
from pomp_jax.motion.skeleton import ancestors
from pomp_jax.motion.types import Clip, Skeleton

FOOT_PATTERN = re.compile(r"(foot|ankle|toe|heel)", re.IGNORECASE)

# Names of the feature arrays written by `prepare`, with their per-frame shape as a function of
# (J joints, S trajectory samples, K feet). Used for validation and documentation.
PREPARE_KEYS = (
    "positions", "velocities", "rot6d", "root_velocity", "root_position", "root_yaw",
    "traj_positions", "traj_directions", "contacts", "window_valid",
    "terrain_heights", "local_rotations", "local_translations",
)
# Slots added by later stages (documented here; written by those stages).
LATER_SLOTS = {
    "terrain_heights": "prepare writes flat ground (zeros); terrain fitting overwrites it (3 lines x S samples)",
    "impulses": "pomp simulate: per-collider contact impulses, (F, N_colliders, 3), root frame, N s",
    "sim_positions": "pomp simulate: simulated joint positions, (F, J, 3), root frame",
    "sim_velocities": "pomp simulate: simulated joint velocities, (F, J, 3), root frame",
    "sim_failed": "pomp simulate: per-frame tracking failure flag, (F,)",
    "phase_input": "pomp phase: input phase features, (F, 2 C S)",
    "phase_output": "pomp phase: future-half phase variables, (F, 5 C (S//2 + 1))",
    "ground_height": "terrain stages: the terrain height under the root (F,), m, the root frame origin's y "
                     "(absent: flat ground, 0)",
}

# (..., 2) canonical (x, z) -> (...,) terrain height (m): the ground a clip stands on.
GroundFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class FeatureConfig:
    """Parameters of the motion variables. Times in seconds so any frame rate works.

    trajectory_samples: L + 1 = 13 in the paper (L = 12), centred on the frame.
    trajectory_spacing_s: 1/6 s between samples (10 frames at 60 fps).
    facing_smoothing_s: Gaussian sigma of the facing direction (PFNN: 20 frames at 60 fps).
    contact_height_m: a foot joint is in contact when less than this above its clip rest height ...
    contact_speed_mps: ... and its horizontal speed is below this.
    terrain_lines: left, centre, right lines of terrain heights.
    """

    trajectory_samples: int = 13
    trajectory_spacing_s: float = 1.0 / 6.0
    facing_smoothing_s: float = 1.0 / 3.0
    contact_height_m: float = 0.05
    contact_speed_mps: float = 0.6
    terrain_lines: int = 3

    def __post_init__(self) -> None:
        if self.trajectory_samples < 1 or self.trajectory_samples % 2 == 0:
            raise ValueError(f"trajectory_samples must be odd and >= 1, got {self.trajectory_samples}")
        if not self.trajectory_spacing_s > 0:
            raise ValueError(f"trajectory_spacing_s must be > 0, got {self.trajectory_spacing_s}")

    def sample_offsets(self, fps: float) -> np.ndarray:
        """Frame offsets of the trajectory samples, e.g. [-60, -50, ..., 60] at 60 fps."""
        half = self.trajectory_samples // 2
        return np.round(np.arange(-half, half + 1) * self.trajectory_spacing_s * fps).astype(np.int64)


# ------------------------------------------------------------------------------------------------------
# Skeleton roles: root joint, left/right "across" pairs, feet


def _depths(parents: tuple[int, ...]) -> list[int]:
    d: list[int] = []
    for p in parents:
        d.append(0 if p < 0 else d[p] + 1)
    return d


def _is_ancestor(parents: tuple[int, ...], a: int, b: int) -> bool:
    """a is b or one of b's ancestors."""
    return a == b or a in ancestors(parents, b)


def across_pairs(skeleton: Skeleton, global_positions: np.ndarray, pairs: list[tuple[int, int]],
                 *, min_separation_m: float = 0.05, count: int = 2) -> list[tuple[int, int]]:
    """The ``count`` left/right pairs nearest the root whose joints are apart (hips, then shoulders).

    pairs: (left, right) joint index pairs (see ``canonical.mirror_pairs``). Pairs closer than
    ``min_separation_m`` on average (e.g. CMU's zero-length hip joints) and pairs below an already chosen
    pair are skipped.
    """
    depth = _depths(skeleton.parents)
    sep = {p: float(np.mean(np.linalg.norm(global_positions[:, p[0]] - global_positions[:, p[1]], axis=-1)))
           for p in pairs}
    chosen: list[tuple[int, int]] = []
    for lr in sorted(pairs, key=lambda p: (depth[p[0]], p[0])):
        if sep[lr] < min_separation_m:
            continue
        if any(_is_ancestor(skeleton.parents, c[0], lr[0]) or _is_ancestor(skeleton.parents, c[1], lr[1])
               for c in chosen):
            continue
        chosen.append(lr)
        if len(chosen) == count:
            break
    if not chosen:
        raise ValueError(f"no left/right joint pair at least {min_separation_m} m apart in skeleton "
                         f"({', '.join(skeleton.names)}); pass the pairs explicitly")
    return chosen


_LEFT = re.compile(r"(left|LEFT|Left)|([_.\- ][Ll]$)|(^[Ll](?=[A-Z0-9_.\-]))")


def is_left(name: str) -> bool:
    """Whether a joint name marks the left side (Left/left_, _L/.L suffix, L/l prefix before a capital)."""
    return bool(_LEFT.search(name))


def left_right_pairs(names) -> list[tuple[int, int]]:
    """(left, right) index pairs from the mirror permutation of ``canonical.mirror_pairs``."""
    perm = mirror_pairs(list(names))
    pairs = []
    for a, b in enumerate(perm):
        if a < b:
            la, lb = is_left(names[a]), is_left(names[b])
            if la == lb:  # twins named only by a bare leading letter (CMU "lhand"/"rhand")
                la, lb = names[a][:1] in "lL", names[b][:1] in "lL"
            if la == lb:
                raise ValueError(f"cannot tell which of {names[a]!r} and {names[b]!r} is the left joint")
            pairs.append((a, b) if la else (b, a))
    if not pairs:
        shown = ", ".join(names[:40]) + (f", ... ({len(names)} joints)" if len(names) > 40 else "")
        raise ValueError(f"no left/right joint pairs found by name in ({shown})")
    return pairs


def foot_joints(skeleton: Skeleton, names: list[str] | None = None) -> list[int]:
    """Indices of foot joints: given names, or every joint whose name matches foot/ankle/toe/heel."""
    if names:
        return [skeleton.index(n) for n in names]
    idx = [j for j, n in enumerate(skeleton.names) if FOOT_PATTERN.search(n)]
    if not idx:
        raise ValueError(f"no foot joints found by name in ({', '.join(skeleton.names)}); pass them explicitly")
    return idx


# ------------------------------------------------------------------------------------------------------
# Geometry helpers (numpy)


def rotate_y(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) about +Y by ``angle`` (...,) radians (broadcast over the last axis)."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    x, y, z = v[..., 0:1], v[..., 1:2], v[..., 2:3]
    return np.concatenate([c * x + s * z, y, -s * x + c * z], axis=-1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap radians to (-pi, pi]."""
    return np.angle(np.exp(1j * a))


def facing_directions(global_positions: np.ndarray, pairs: list[tuple[int, int]], fps: float,
                      smoothing_s: float) -> np.ndarray:
    """(F, 3) unit horizontal facing: cross(across, up), across = sum over pairs of (left - right)."""
    across = sum(global_positions[:, l] - global_positions[:, r] for l, r in pairs)
    fwd = np.cross(across, np.array([0.0, 1.0, 0.0]))
    fwd[:, 1] = 0.0
    if smoothing_s > 0:
        fwd = gaussian_filter1d(fwd, smoothing_s * fps, axis=0, mode="nearest")
    n = np.linalg.norm(fwd, axis=-1, keepdims=True)
    if np.any(n < 1e-8):
        raise ValueError("facing direction undefined (left/right joints aligned with the vertical)")
    return fwd / n


def finite_difference(x: np.ndarray, fps: float) -> np.ndarray:
    """Backward difference (x_i - x_{i-1}) * fps along axis 0; frame 0 takes frame 1's value."""
    if len(x) < 2:
        return np.zeros_like(x)
    d = np.empty_like(x)
    d[1:] = (x[1:] - x[:-1]) * fps
    d[0] = d[1]
    return d


# ------------------------------------------------------------------------------------------------------
# The motion variables


def root_frame_origin(root_position: np.ndarray, ground_height: np.ndarray | None = None) -> np.ndarray:
    """Root frame origins (F, 3): the root's (x, z) at the ground's height under it (``ground_height`` (F,),
    None: flat ground, y = 0)."""
    o = np.asarray(root_position, np.float64) * np.array([1.0, 0.0, 1.0])
    if ground_height is not None:
        o[:, 1] = np.asarray(ground_height, np.float64)
    return o


def root_frame_to_world(positions: np.ndarray, root_position: np.ndarray, root_yaw: np.ndarray,
                        ground_height: np.ndarray | None = None) -> np.ndarray:
    """World joint positions (F, J, 3) of root-frame ``positions`` (F, J, 3), the inverse of
    ``motion_features``' positions (root_position (F, 3), root_yaw (F,), ground_height (F,) or None)."""
    yaw = np.asarray(root_yaw, np.float64)
    origin = root_frame_origin(root_position, ground_height)
    return rotate_y(np.asarray(positions, np.float64), yaw[:, None]) + origin[:, None]


def motion_features(clip: Clip, global_rotations: np.ndarray, global_positions: np.ndarray, *,
                    root: int, pairs: list[tuple[int, int]], feet: list[int],
                    cfg: FeatureConfig = FeatureConfig(), ground: GroundFn | None = None) -> dict[str, np.ndarray]:
    """All prepare-stage arrays for one canonical clip (metres, Y up).

    global_rotations (F, J, 4) and global_positions (F, J, 3) are the clip's FK. ``ground``: the terrain the
    clip stands on (None: flat, y = 0); the root frame's origin is at its height under the root, written as
    ``ground_height`` (F,) when given. Returns a dict of float32 (int32 for labels, bool for masks) arrays with
    leading axis F; see ``PREPARE_KEYS``.
    """
    f, j = global_positions.shape[:2]
    fps = clip.fps
    gp = global_positions.astype(np.float64)
    facing = facing_directions(gp, across_pairs(clip.skeleton, gp, pairs), fps, cfg.facing_smoothing_s)
    yaw = np.arctan2(facing[:, 0], facing[:, 2])                     # heading about +Y
    root_pos = gp[:, root].copy()
    ground_height = None if ground is None else np.asarray(ground(root_pos[:, [0, 2]]), np.float64)
    root_ground = root_frame_origin(root_pos, ground_height)          # root frame origin, on the ground

    local_p = rotate_y(gp - root_ground[:, None], -yaw[:, None])
    world_v = finite_difference(gp, fps)
    local_v = rotate_y(world_v, -yaw[:, None])

    # Rotations: local ones, except the root joint's which is made relative to the root frame.
    loc_q = np.asarray(clip.rotations, np.float64).copy()
    loc_q[:, root] = R.quat_mul(R.yaw_to_quat(-yaw), np.asarray(global_rotations[:, root], np.float64))
    rot6d = R.quat_to_sixd(loc_q)

    # Root transformation d_i: displacement from i-1 to i in the frame of i-1, and yaw rate.
    dpos = finite_difference(root_ground, fps)                       # world, m/s
    prev_yaw = np.concatenate([yaw[:1], yaw[:-1]])
    v_local = rotate_y(dpos, -prev_yaw)
    yaw_rate = np.empty(f)
    yaw_rate[1:] = wrap_angle(np.diff(yaw)) * fps
    yaw_rate[0] = yaw_rate[1] if f > 1 else 0.0
    root_velocity = np.stack([v_local[:, 0], v_local[:, 2], yaw_rate], axis=-1)

    # Trajectory window.
    offsets = cfg.sample_offsets(fps)
    idx = np.arange(f)[:, None] + offsets[None, :]
    window_valid = (idx.min(axis=1) >= 0) & (idx.max(axis=1) < f)
    idx = np.clip(idx, 0, f - 1)
    tp = rotate_y(root_ground[idx] - root_ground[:, None], -yaw[:, None])
    td = rotate_y(facing[idx], -yaw[:, None])

    # Foot contacts: near the joint's rest height and slow horizontally.
    fh = gp[:, feet, 1]
    rest = np.percentile(fh, 5, axis=0)
    hspeed = np.linalg.norm(world_v[:, feet][..., [0, 2]], axis=-1)
    contacts = (fh < rest + cfg.contact_height_m) & (hspeed < cfg.contact_speed_mps)

    s = cfg.trajectory_samples
    extra = {} if ground_height is None else {"ground_height": ground_height.astype(np.float32)}
    return {
        **extra,
        "positions": local_p.astype(np.float32),
        "velocities": local_v.astype(np.float32),
        "rot6d": rot6d.astype(np.float32),
        "root_velocity": root_velocity.astype(np.float32),
        "root_position": root_pos.astype(np.float32),
        "root_yaw": yaw.astype(np.float32),
        "traj_positions": tp[..., [0, 2]].astype(np.float32),
        "traj_directions": td[..., [0, 2]].astype(np.float32),
        "contacts": contacts.astype(np.float32),
        "window_valid": window_valid,
        "terrain_heights": np.zeros((f, cfg.terrain_lines, s), np.float32),
        "local_rotations": np.asarray(clip.rotations, np.float32),
        "local_translations": np.asarray(clip.translations, np.float32),
    }

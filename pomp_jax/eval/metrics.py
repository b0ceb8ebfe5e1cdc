"""Evaluation metrics as pure JAX functions (POMP Sec. 4.3-4.4, Tables 1-3).

Every per-clip metric is written for ONE clip and has a ``*_batch`` twin that ``jax.vmap``s it over a
leading clip (or character) axis; variable-length clips are padded to a common length and passed with a
frame mask (``mask``: (F,) bool, True = real frame). Inputs are canonical: metres, Y up, ground at y = 0
unless a terrain height is given; time enters only through ``fps`` (never assumed).

Metrics and the reference each follows (see docs/metrics.md for the full text):

- Frechet Motion Distance (FMD), as FID (Heusel et al. 2017) on motion-encoder features:
  ``d^2 = ||mu1 - mu2||^2 + Tr(C1 + C2 - 2 (C1 C2)^{1/2})``; unit: squared feature units.
- Foot skating as MANN (Zhang et al. 2018): ``s = v * (2 - 2^(h/H))`` for foot height h < H, 0 above;
  v = horizontal foot speed (m/s), mean over frames and feet; unit m/s.
- Penetration (Table 2): share of frames with a foot more than ``tolerance`` below the surface; mean depth.
- Floating: share of frames with a foot marked in contact more than ``tolerance`` above the surface.
- MPJPE (mm) and success (PHC, Luo et al. 2023: a clip fails if a joint is > 0.5 m off at any frame).
- Jerk: mean |third difference| of joint positions (m/s^3) after subsampling to 30 fps (issue 22's measure).
- Runtime per frame (ms) and parameter count.
"""

from __future__ import annotations

import functools
import statistics
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError, ShapeError, check_shape
from pomp_jax.nn import count_params

Array = jax.Array

# MANN-style foot-height thresholds H (metres). MANN (Zhang et al. 2018) uses H = 2.5 cm; the split
# 2.5 cm for toes / 3.3 cm for heels is the convention this project's brief asks for (see docs/metrics.md
# for what could and could not be verified). Pass per-foot thresholds as an (n_feet,) array.
TOE_HEIGHT_THRESHOLD = 0.025
HEEL_HEIGHT_THRESHOLD = 0.033
# PHC (Luo et al. 2023) success threshold: 0.5 m.
SUCCESS_THRESHOLD = 0.5
# Jerk is measured on the motion subsampled to this rate (frames per second).
JERK_FPS = 30.0


# ----------------------------------------------------------------------------------------- helpers

def _frame_mask(mask: Array | None, num_frames: int) -> Array:
    """(F,) float mask (1 = valid frame)."""
    if mask is None:
        return jnp.ones((num_frames,), jnp.float32)
    check_shape("mask", mask, (num_frames,))
    return jnp.asarray(mask).astype(jnp.float32)


def _safe_div(num: Array, den: Array) -> Array:
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)


def _foot_heights(foot_positions: Array, terrain_height: Array | None, foot_height_offset) -> Array:
    """(F, n_feet) height of each foot above the surface under it, metres."""
    y = foot_positions[..., 1]
    if terrain_height is not None:
        check_shape("terrain_height", terrain_height, tuple(y.shape))
        y = y - terrain_height
    return y - jnp.asarray(foot_height_offset, y.dtype)


def _check_feet(foot_positions: Array) -> None:
    check_shape("foot_positions", foot_positions, (None, None, 3))


def _vmap_clips(fn: Callable, clip_args: tuple) -> Any:
    """vmap ``fn`` over axis 0 of every array in ``clip_args``; None entries stay None."""
    in_axes = tuple(None if a is None else 0 for a in clip_args)
    return jax.vmap(fn, in_axes=in_axes)(*clip_args)


def pad_clips(clips: Sequence[Any], length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stack clips of different lengths (each (F_i, ...)) into (B, F, ...) plus a (B, F) bool frame mask.

    Padding repeats each clip's last frame (so finite differences there are zero; the mask excludes it
    anyway). ``length`` defaults to the longest clip; choosing a few fixed lengths avoids one compilation
    per distinct clip length when calling the ``*_batch`` metrics. Host-side (numpy).
    """
    if not clips:
        raise PompInputError("no clips given", field="clips")
    arrs = [np.asarray(c) for c in clips]
    tail = arrs[0].shape[1:]
    for i, a in enumerate(arrs):
        if a.ndim < 1 or a.shape[1:] != tail or a.shape[0] == 0:
            raise ShapeError(f"clip {i} has shape {a.shape}; expected (F > 0, {', '.join(map(str, tail))})",
                             field="clips")
    n = max(a.shape[0] for a in arrs) if length is None else int(length)
    if any(a.shape[0] > n for a in arrs):
        raise ShapeError(f"a clip is longer than length={n}", field="length")
    out = np.empty((len(arrs), n) + tail, arrs[0].dtype)
    mask = np.zeros((len(arrs), n), bool)
    for i, a in enumerate(arrs):
        out[i, : a.shape[0]] = a
        out[i, a.shape[0]:] = a[-1]
        mask[i, : a.shape[0]] = True
    return out, mask


# ------------------------------------------------------------------------------------------- FMD

def sqrtm_psd(matrix: Array, eps: float = 0.0) -> Array:
    """Square root of a symmetric PSD matrix (D, D) by eigendecomposition (negative eigenvalues -> 0)."""
    m = 0.5 * (matrix + matrix.T)
    w, v = jnp.linalg.eigh(m)
    w = jnp.sqrt(jnp.clip(w, eps, None))
    return (v * w) @ v.T


def trace_sqrt_product(cov1: Array, cov2: Array) -> Array:
    """Tr((cov1 @ cov2)^{1/2}) for symmetric PSD cov1, cov2.

    cov1 @ cov2 is similar to S = cov1^{1/2} cov2 cov1^{1/2} (symmetric PSD), so the eigenvalues of the
    principal square root of cov1 @ cov2 are the square roots of the eigenvalues of S.
    """
    s1 = sqrtm_psd(cov1)
    s = s1 @ cov2 @ s1
    w = jnp.linalg.eigvalsh(0.5 * (s + s.T))
    return jnp.sum(jnp.sqrt(jnp.clip(w, 0.0, None)))


@jax.jit
def frechet_distance(mu1: Array, cov1: Array, mu2: Array, cov2: Array) -> Array:
    """Frechet distance between N(mu1, cov1) and N(mu2, cov2) (the squared 2-Wasserstein distance).

    mu: (D,), cov: (D, D). Returns ``||mu1-mu2||^2 + Tr(cov1) + Tr(cov2) - 2 Tr((cov1 cov2)^{1/2})``,
    in squared feature units, clamped at 0 (round-off can make it slightly negative). As FID.
    """
    d = mu1.shape[-1]
    check_shape("mu1", mu1, (d,))
    check_shape("mu2", mu2, (d,))
    check_shape("cov1", cov1, (d, d))
    check_shape("cov2", cov2, (d, d))
    diff = mu1 - mu2
    val = diff @ diff + jnp.trace(cov1) + jnp.trace(cov2) - 2.0 * trace_sqrt_product(cov1, cov2)
    return jnp.maximum(val, 0.0)


def feature_statistics(features: Array, mask: Array | None = None) -> tuple[Array, Array]:
    """Mean (D,) and unbiased covariance (D, D) of features (N, D); ``mask`` (N,) selects rows."""
    check_shape("features", features, (None, None))
    n = features.shape[0]
    w = _frame_mask(mask, n)
    count = jnp.sum(w)
    mu = jnp.sum(features * w[:, None], axis=0) / jnp.maximum(count, 1.0)
    xc = (features - mu) * w[:, None]
    cov = xc.T @ xc / jnp.maximum(count - 1.0, 1.0)
    return mu, cov


@jax.jit
def fmd(features_gen: Array, features_real: Array, mask_gen: Array | None = None,
        mask_real: Array | None = None) -> Array:
    """Frechet Motion Distance between generated (N1, D) and real (N2, D) feature sets (as FID).

    Features are the pooled embeddings of ``pomp_jax.eval.fmd_encoder`` (one per 1 s window). Needs
    N > D samples per set for a full-rank covariance (fewer still works, the estimate is just noisier).
    """
    if features_gen.ndim != 2 or features_real.ndim != 2 or features_gen.shape[1] != features_real.shape[1]:
        raise ShapeError(f"features_gen {features_gen.shape} and features_real {features_real.shape}: "
                         "expected (N1, D) and (N2, D) with the same D", field="features")
    mu1, c1 = feature_statistics(features_gen, mask_gen)
    mu2, c2 = feature_statistics(features_real, mask_real)
    return frechet_distance(mu1, c1, mu2, c2)


# ------------------------------------------------------------------------------------ foot skating

@jax.jit
def foot_skating_per_frame(foot_positions: Array, fps, *, terrain_height: Array | None = None,
                           height_threshold=TOE_HEIGHT_THRESHOLD, foot_height_offset=0.0) -> Array:
    """MANN foot skating per frame pair and foot: (F-1, n_feet), m/s.

    foot_positions: (F, n_feet, 3) metres, Y up. fps: frames per second (scalar; may be traced).
    terrain_height: optional (F, n_feet) surface height under each foot (h is measured above it).
    height_threshold: H in metres, scalar or (n_feet,) (toes 0.025, heels 0.033).
    foot_height_offset: height of the foot joint above the sole when standing (scalar or (n_feet,)),
      subtracted from h, so that a planted ankle joint counts as h = 0.

    For frames t, t+1: v = ||(p_{t+1} - p_t)_{xz}|| * fps, h = mean of the two heights clamped at >= 0,
    s = v * clip(2 - 2^(h/H), 0, 1): full speed when on the ground, 0 at and above H.
    """
    _check_feet(foot_positions)
    h = _foot_heights(foot_positions, terrain_height, foot_height_offset)
    disp = foot_positions[1:, :, :] - foot_positions[:-1, :, :]
    v = jnp.sqrt(disp[..., 0] ** 2 + disp[..., 2] ** 2 + 1e-20) * jnp.asarray(fps, foot_positions.dtype)
    hm = jnp.maximum(0.5 * (h[1:] + h[:-1]), 0.0)
    big_h = jnp.asarray(height_threshold, foot_positions.dtype)
    weight = jnp.clip(2.0 - jnp.exp2(hm / big_h), 0.0, 1.0)
    return v * weight


@jax.jit
def foot_skating(foot_positions: Array, fps, *, mask: Array | None = None,
                 terrain_height: Array | None = None, height_threshold=TOE_HEIGHT_THRESHOLD,
                 foot_height_offset=0.0) -> Array:
    """Mean MANN foot skating of one clip, m/s (mean over valid frame pairs and feet).

    mask: (F,) valid frames; a pair (t, t+1) counts when both are valid. See ``foot_skating_per_frame``.
    """
    s = foot_skating_per_frame(foot_positions, fps, terrain_height=terrain_height,
                               height_threshold=height_threshold, foot_height_offset=foot_height_offset)
    m = _frame_mask(mask, foot_positions.shape[0])
    pair = m[1:] * m[:-1]
    return _safe_div(jnp.sum(s * pair[:, None]), jnp.sum(pair) * s.shape[1])


@jax.jit
def foot_skating_batch(foot_positions: Array, fps, *, mask: Array | None = None,
                       terrain_height: Array | None = None, height_threshold=TOE_HEIGHT_THRESHOLD,
                       foot_height_offset=0.0) -> Array:
    """``foot_skating`` over clips: foot_positions (B, F, n_feet, 3), mask (B, F), terrain (B, F, n_feet),
    fps scalar or (B,). Returns (B,) m/s."""
    check_shape("foot_positions", foot_positions, (None, None, None, 3))
    fps_arr = jnp.asarray(fps, foot_positions.dtype)
    fps_axis = 0 if fps_arr.ndim == 1 else None

    def one(p, f, m, t):
        return foot_skating(p, f, mask=m, terrain_height=t, height_threshold=height_threshold,
                            foot_height_offset=foot_height_offset)

    return jax.vmap(one, in_axes=(0, fps_axis, None if mask is None else 0,
                                  None if terrain_height is None else 0))(
        foot_positions, fps_arr, mask, terrain_height)


# --------------------------------------------------------------------------- penetration / floating

class Penetration(NamedTuple):
    """ratio: share of valid frames with any foot deeper than the tolerance (0..1).
    mean_depth: mean depth (m) over the (frame, foot) samples deeper than the tolerance (0 if none).
    max_depth: deepest penetration (m) over valid frames (0 if none)."""
    ratio: Array
    mean_depth: Array
    max_depth: Array


@jax.jit
def penetration(foot_positions: Array, *, mask: Array | None = None, terrain_height: Array | None = None,
                tolerance: float = 0.01, foot_height_offset=0.0) -> Penetration:
    """Foot penetration of one clip. foot_positions (F, n_feet, 3) m; terrain_height (F, n_feet) or None
    (flat ground y = 0); tolerance in metres (default 1 cm): a foot counts as penetrating when it is more
    than ``tolerance`` below the surface."""
    _check_feet(foot_positions)
    depth = -_foot_heights(foot_positions, terrain_height, foot_height_offset)   # (F, n_feet), >0 below
    m = _frame_mask(mask, foot_positions.shape[0])
    pen = (depth > tolerance) & (m[:, None] > 0)
    frame_pen = jnp.any(pen, axis=1).astype(jnp.float32)
    ratio = _safe_div(jnp.sum(frame_pen), jnp.sum(m))
    mean_depth = _safe_div(jnp.sum(jnp.where(pen, depth, 0.0)), jnp.sum(pen.astype(jnp.float32)))
    max_depth = jnp.max(jnp.where(pen, depth, 0.0))
    return Penetration(ratio, mean_depth, max_depth)


@jax.jit
def penetration_batch(foot_positions: Array, *, mask: Array | None = None,
                      terrain_height: Array | None = None, tolerance: float = 0.01,
                      foot_height_offset=0.0) -> Penetration:
    """``penetration`` over clips (B, F, n_feet, 3); each field of the result is (B,)."""
    check_shape("foot_positions", foot_positions, (None, None, None, 3))
    return _vmap_clips(
        lambda p, m, t: penetration(p, mask=m, terrain_height=t, tolerance=tolerance,
                                    foot_height_offset=foot_height_offset),
        (foot_positions, mask, terrain_height))


@jax.jit
def floating(foot_positions: Array, contacts: Array, *, mask: Array | None = None,
             terrain_height: Array | None = None, tolerance: float = 0.01,
             foot_height_offset=0.0) -> Array:
    """Share of valid frames (0..1) where some foot marked in contact is more than ``tolerance`` (m)
    above the surface. contacts: (F, n_feet) bool (e.g. the model's predicted contact labels)."""
    _check_feet(foot_positions)
    check_shape("contacts", contacts, tuple(foot_positions.shape[:2]))
    h = _foot_heights(foot_positions, terrain_height, foot_height_offset)
    m = _frame_mask(mask, foot_positions.shape[0])
    bad = (h > tolerance) & jnp.asarray(contacts).astype(bool)
    frame_bad = jnp.any(bad, axis=1).astype(jnp.float32) * m
    return _safe_div(jnp.sum(frame_bad), jnp.sum(m))


@jax.jit
def floating_batch(foot_positions: Array, contacts: Array, *, mask: Array | None = None,
                   terrain_height: Array | None = None, tolerance: float = 0.01,
                   foot_height_offset=0.0) -> Array:
    """``floating`` over clips: (B, F, n_feet, 3), contacts (B, F, n_feet). Returns (B,)."""
    check_shape("foot_positions", foot_positions, (None, None, None, 3))
    return _vmap_clips(
        lambda p, c, m, t: floating(p, c, mask=m, terrain_height=t, tolerance=tolerance,
                                    foot_height_offset=foot_height_offset),
        (foot_positions, contacts, mask, terrain_height))


# ------------------------------------------------------------------------------ falls

FALL_FRACTION = 0.5


def fall_summary(root_height: np.ndarray, standing_height: float, mask: np.ndarray | None = None,
                 fraction: float = FALL_FRACTION) -> dict:
    """Falls of a batch: a frame is fallen when the root joint is lower than ``fraction`` (0.5) of its
    standing height above the surface under it (issue 19's criterion). root_height (B, F) m above the surface;
    standing_height m; mask (B, F) the frames counted (default all). Returns the share of counted frames that
    are fallen (mean over clips), the clips with a fallen frame, and per clip its fallen frames and first fallen
    frame (or None)."""
    h = np.asarray(root_height, np.float64)
    check_shape("root_height", h, (None, None))
    m = np.ones(h.shape, bool) if mask is None else np.asarray(mask, bool)
    check_shape("mask", m, h.shape)
    if not standing_height > 0:
        raise PompInputError(f"standing_height={standing_height}; expected > 0 m", field="standing_height")
    fallen = (h < fraction * standing_height) & m
    first = [int(np.flatnonzero(r)[0]) if r.any() else None for r in fallen]
    share = fallen.sum(1) / np.maximum(m.sum(1), 1)
    return {"fallen_share": float(np.mean(share)), "clips_fallen": int(fallen.any(1).sum()), "clips": int(h.shape[0]),
            "fallen_frames": [int(k) for k in fallen.sum(1)], "first_fall_frame": first,
            "standing_root_height_m": float(standing_height), "fall_fraction": fraction}


# ------------------------------------------------------------------------------ MPJPE and success

def collider_metrics(clear: np.ndarray, mask: np.ndarray, tolerance: float = 0.01) -> dict[str, float]:
    """Collider penetration from ``foot_collider_clearance`` (B, F, n): share of the ``mask`` frames with
    some foot collider more than ``tolerance`` m below the surface (mean over clips), and the mean depth (m)
    of those samples."""
    depth = -np.asarray(clear, np.float64)
    pen = (depth > tolerance) & np.asarray(mask, bool)[..., None]
    frames = np.any(pen, axis=-1)
    per_clip = frames.sum(1) / np.maximum(np.asarray(mask, bool).sum(1), 1)
    return {"collider_penetration": float(np.mean(per_clip)),
            "collider_penetration_mean_depth_m": float(depth[pen].mean()) if pen.any() else 0.0}


def _joint_errors(pred: Array, ref: Array) -> Array:
    check_shape("pred", pred, (None, None, 3))
    check_shape("ref", ref, tuple(pred.shape))
    return jnp.sqrt(jnp.sum((pred - ref) ** 2, axis=-1) + 1e-20)          # (F, J) metres


def _joint_weights(joint_mask: Array | None, num_joints: int) -> Array:
    if joint_mask is None:
        return jnp.ones((num_joints,), jnp.float32)
    check_shape("joint_mask", joint_mask, (num_joints,))
    return jnp.asarray(joint_mask).astype(jnp.float32)


@jax.jit
def mpjpe(pred: Array, ref: Array, *, mask: Array | None = None, joint_mask: Array | None = None) -> Array:
    """Mean per-joint position error of one clip in MILLIMETRES.

    pred, ref: (F, J, 3) global joint positions in metres. mask: (F,) valid frames; joint_mask: (J,)
    joints to include. MPJPE = 1000 * mean_{t,j} ||pred[t,j] - ref[t,j]||.
    """
    e = _joint_errors(pred, ref)
    w = _frame_mask(mask, pred.shape[0])[:, None] * _joint_weights(joint_mask, pred.shape[1])[None, :]
    return 1000.0 * _safe_div(jnp.sum(e * w), jnp.sum(w))


@functools.partial(jax.jit, static_argnames=("reduction",))
def tracking_success(pred: Array, ref: Array, *, mask: Array | None = None,
                     joint_mask: Array | None = None, threshold: float = SUCCESS_THRESHOLD,
                     reduction: str = "max") -> Array:
    """True when the clip is tracked: no valid frame has a joint error over ``threshold`` metres (0.5).

    reduction="max" (default): fail if ANY joint at any frame is over the threshold (POMP Sec. 4.4's
    wording of PHC's metric). reduction="mean": fail if the per-frame MEAN joint error is over it (the
    "use_mean" variant found in PHC's released code, inherited from UHC).
    """
    if reduction not in ("max", "mean"):
        raise PompInputError(f"reduction {reduction!r}; expected 'max' or 'mean'", field="reduction")
    e = _joint_errors(pred, ref)
    jw = _joint_weights(joint_mask, pred.shape[1])
    if reduction == "max":
        per_frame = jnp.max(jnp.where(jw[None, :] > 0, e, 0.0), axis=1)
    else:
        per_frame = _safe_div(jnp.sum(e * jw[None, :], axis=1), jnp.sum(jw))
    valid = _frame_mask(mask, pred.shape[0]) > 0
    return ~jnp.any(valid & (per_frame > threshold))


@jax.jit
def mpjpe_batch(pred: Array, ref: Array, *, mask: Array | None = None,
                joint_mask: Array | None = None) -> Array:
    """``mpjpe`` over clips: (B, F, J, 3), mask (B, F), joint_mask (J,) shared. Returns (B,) mm."""
    check_shape("pred", pred, (None, None, None, 3))
    return _vmap_clips(lambda p, r, m: mpjpe(p, r, mask=m, joint_mask=joint_mask), (pred, ref, mask))


@functools.partial(jax.jit, static_argnames=("reduction",))
def tracking_success_batch(pred: Array, ref: Array, *, mask: Array | None = None,
                           joint_mask: Array | None = None, threshold: float = SUCCESS_THRESHOLD,
                           reduction: str = "max") -> Array:
    """``tracking_success`` over clips; returns (B,) bool. The success RATE is its mean."""
    check_shape("pred", pred, (None, None, None, 3))
    return _vmap_clips(
        lambda p, r, m: tracking_success(p, r, mask=m, joint_mask=joint_mask, threshold=threshold,
                                         reduction=reduction),
        (pred, ref, mask))


def tracking_summary(pred: Array, ref: Array, *, mask: Array | None = None,
                     joint_mask: Array | None = None, threshold: float = SUCCESS_THRESHOLD,
                     reduction: str = "max") -> dict[str, float]:
    """Table 3 numbers over a batch of clips: success rate (0..1), MPJPE (mm) over all clips and over
    the successful ones (PHC reports MPJPE on the successful clips)."""
    ok = tracking_success_batch(pred, ref, mask=mask, joint_mask=joint_mask, threshold=threshold,
                                reduction=reduction)
    err = mpjpe_batch(pred, ref, mask=mask, joint_mask=joint_mask)
    okf = ok.astype(jnp.float32)
    return {
        "success_rate": float(jnp.mean(okf)),
        "mpjpe_mm": float(jnp.mean(err)),
        "mpjpe_success_mm": float(_safe_div(jnp.sum(err * okf), jnp.sum(okf))),
        "num_clips": int(ok.shape[0]),
    }


# ------------------------------------------------------------------------------------------- jerk

def jerk_stride(fps: float, target_fps: float = JERK_FPS) -> int:
    """Subsampling stride from ``fps`` to ``target_fps`` (an integer ratio, else PompInputError)."""
    r = float(fps) / float(target_fps)
    if r < 1.0 - 1e-6 or abs(r - round(r)) > 1e-6:
        raise PompInputError(f"fps {fps:g} is not a whole multiple of the jerk rate {target_fps:g}", field="fps")
    return int(round(r))


@functools.partial(jax.jit, static_argnames=("stride",))
def jerk(positions: Array, stride: int, target_fps: float = JERK_FPS, *, mask: Array | None = None,
         joint_mask: Array | None = None) -> Array:
    """Mean jerk of one clip in m/s^3: positions (F, J, 3) m subsampled every ``stride`` frames (to
    ``target_fps``), third difference p[k+3] - 3 p[k+2] + 3 p[k+1] - p[k] times target_fps^3, its norm
    averaged over the ``joint_mask`` (J,) joints and the subsampled k whose four frames are all in ``mask`` (F,)."""
    check_shape("positions", positions, (None, None, 3))
    m = _frame_mask(mask, positions.shape[0])[::stride]
    p = positions[::stride]
    d3 = p[3:] - 3.0 * p[2:-1] + 3.0 * p[1:-2] - p[:-3]
    mag = jnp.sqrt(jnp.sum(d3 * d3, axis=-1) + 1e-20) * target_fps ** 3              # (K - 3, J)
    valid = m[3:] * m[2:-1] * m[1:-2] * m[:-3]
    w = valid[:, None] * _joint_weights(joint_mask, positions.shape[1])[None, :]
    return _safe_div(jnp.sum(mag * w), jnp.sum(w))


def jerk_batch(positions: Array, fps: float, *, mask: Array | None = None, joint_mask: Array | None = None,
               target_fps: float = JERK_FPS) -> Array:
    """``jerk`` over clips (B, F, J, 3) at ``fps`` (a whole multiple of ``target_fps``), mask (B, F),
    joint_mask (J,) shared. Returns (B,) m/s^3."""
    check_shape("positions", positions, (None, None, None, 3))
    stride = jerk_stride(fps, target_fps)
    return _vmap_clips(lambda p, m: jerk(p, stride, target_fps, mask=m, joint_mask=joint_mask), (positions, mask))


# ------------------------------------------------------------------------- runtime and model size

class RuntimeStats(NamedTuple):
    """Wall-clock time per frame in milliseconds over ``repeats`` timed calls (after warm-up)."""
    mean_ms: float
    std_ms: float
    median_ms: float
    min_ms: float
    max_ms: float
    repeats: int
    frames_per_call: int
    device: str


def runtime_per_frame(fn: Callable, *args, frames_per_call: int = 1, warmup: int = 3, repeats: int = 20,
                      jit: bool = True, **kwargs) -> RuntimeStats:
    """Time ``fn(*args, **kwargs)``: jit it (unless ``jit=False``), call it ``warmup`` times (compile and
    caches), then time ``repeats`` calls, each ended by ``jax.block_until_ready`` on the output.

    frames_per_call: motion frames one call produces (e.g. a batch of B characters x T frames); times are
    divided by it. Returns ms/frame statistics (mean, std, median, min, max).
    """
    if frames_per_call < 1 or repeats < 1 or warmup < 0:
        raise PompInputError(f"frames_per_call={frames_per_call}, repeats={repeats}, warmup={warmup}; "
                             "expected frames_per_call >= 1, repeats >= 1, warmup >= 0", field="runtime")
    f = jax.jit(fn) if jit else fn
    for _ in range(warmup):
        jax.block_until_ready(f(*args, **kwargs))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args, **kwargs))
        times.append((time.perf_counter() - t0) * 1000.0 / frames_per_call)
    return RuntimeStats(
        mean_ms=float(statistics.fmean(times)),
        std_ms=float(statistics.pstdev(times)) if len(times) > 1 else 0.0,
        median_ms=float(statistics.median(times)),
        min_ms=float(min(times)),
        max_ms=float(max(times)),
        repeats=repeats,
        frames_per_call=frames_per_call,
        device=str(jax.devices()[0].device_kind),
    )


def parameter_count(params: Any) -> int:
    """Number of scalar parameters in a pytree (``pomp_jax.nn.count_params``)."""
    return count_params(params)


def format_param_count(n: int) -> str:
    """Human-readable count as in POMP Table 1: 55460000 -> '55.46M', 480000 -> '0.48M', 950 -> '950'."""
    if n >= 10_000:
        return f"{n / 1e6:.2f}M"
    return str(int(n))


__all__ = [
    "collider_metrics", "FALL_FRACTION", "fall_summary",
    "TOE_HEIGHT_THRESHOLD", "HEEL_HEIGHT_THRESHOLD", "SUCCESS_THRESHOLD", "pad_clips",
    "sqrtm_psd", "trace_sqrt_product", "frechet_distance", "feature_statistics", "fmd",
    "foot_skating_per_frame", "foot_skating", "foot_skating_batch",
    "Penetration", "penetration", "penetration_batch", "floating", "floating_batch",
    "mpjpe", "mpjpe_batch", "tracking_success", "tracking_success_batch", "tracking_summary",
    "JERK_FPS", "jerk_stride", "jerk", "jerk_batch", "RuntimeStats", "runtime_per_frame", "parameter_count", "format_param_count",
]

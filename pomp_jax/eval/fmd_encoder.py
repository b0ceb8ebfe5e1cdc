"""Motion feature encoder for the Frechet Motion Distance (FMD).

FID needs a network trained on the data domain; for motion, 100STYLE-style evaluations train a style
classifier over short windows and use its penultimate activations. Here:

- window: ``cfg.window_seconds`` of motion (default 1 s, i.e. 60 frames at 60 fps; the frame count comes
  from the clip's fps through ``window_frames``, never assumed);
- input: (B, T, D) per-frame features in the root frame (``root_frame_features``: joint positions and
  joint velocities relative to the ground-projected root and its heading), normalised with dataset
  statistics stored (frozen) in the parameters;
- encoder: a stack of 1D convolutions over time (ELU, layer norm), masked mean pooling over time, a dense
  projection to ``embed_dim``: that pooled embedding (B, embed_dim) is the FMD feature;
- heads: one linear classifier per label set (e.g. content and style), softmax cross-entropy; a label of
  -1 means "unknown" and is ignored.

Everything is plain JAX: ``init(key, cfg, ...) -> params`` (a dict), ``apply`` / ``embed`` / ``loss_fn``
pure functions. Training: ``eval.fmd_train``; the command: ``eval.fmd_cli``.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pomp_jax import checkpoint, nn
from pomp_jax.errors import DatasetError, PompInputError, ShapeError, check_shape
from pomp_jax.motion.features import finite_difference, rotate_y

Array = jax.Array
Params = dict


@dataclass(frozen=True)
class FMDEncoderConfig:
    """in_dim: D, features per frame. heads: classes per label set, e.g. (num_contents, num_styles).
    channels: conv widths; kernel: odd conv kernel (frames); embed_dim: FMD feature size;
    window_seconds: the window length in seconds (1 s as the 100STYLE evaluations' 60 frames at 60 fps);
    dropout: rate before the heads during training; joints: the skeleton's joints whose positions and
    velocities form the features (``canonical.body_joints``: scene nodes above the root-motion joint, such as
    Bandai's static ``joint_Root``, are left out), () for every joint (checkpoints written before the field)."""

    in_dim: int
    heads: tuple[int, ...]
    channels: tuple[int, ...] = (128, 128, 256)
    kernel: int = 5
    embed_dim: int = 128
    window_seconds: float = 1.0
    dropout: float = 0.0
    joints: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.in_dim < 1 or not self.heads or any(h < 2 for h in self.heads) or not self.channels:
            raise PompInputError(f"in_dim={self.in_dim}, heads={self.heads}, channels={self.channels}: "
                                 "expected in_dim >= 1, at least one head with >= 2 classes, >= 1 conv",
                                 field="FMDEncoderConfig")
        if self.kernel < 1 or self.kernel % 2 == 0:
            raise PompInputError(f"kernel={self.kernel}; expected an odd kernel >= 1",
                                 field="FMDEncoderConfig.kernel")
        if self.joints and self.in_dim != 6 * len(self.joints):
            raise PompInputError(f"in_dim={self.in_dim} with {len(self.joints)} joints; expected 6 features "
                                 f"(position, velocity) per joint = {6 * len(self.joints)}",
                                 field="FMDEncoderConfig.joints")


def window_frames(fps: float, seconds: float = 1.0) -> int:
    """Frames in a window of ``seconds`` at ``fps`` (1 s at 60 fps -> 60)."""
    n = int(round(seconds * fps))
    if n < 2:
        raise PompInputError(f"{seconds} s at {fps} fps is {n} frames; expected at least 2",
                             field="window")
    return n


# -------------------------------------------------------------------------------- input features

def root_frame_features(joint_positions, root_yaw, fps, root_index: int = 0) -> np.ndarray:
    """Per-frame encoder input (T, J*6) float32 from global joint positions (T, J, 3), metres, Y up.

    root_yaw: (T,) heading of the character (rad about +Y; 0 = facing +Z, +pi/2 = facing +X).
    Positions: relative to the root projected on the ground (x, z of the root; y stays absolute
    height), rotated into the heading frame. Velocities: backward differences * fps (m/s), rotated into
    the heading frame; frame 0 repeats frame 1's velocity. The same arithmetic as the dataset's
    ``positions`` / ``velocities`` (``features.rotate_y``, ``features.finite_difference``), so windows of
    generated motion and ``dataset_windows`` are comparable. Host-side numpy (float64 math).
    """
    gp = np.asarray(joint_positions, np.float64)
    check_shape("joint_positions", gp, (None, None, 3))
    t, j, _ = gp.shape
    yaw = np.asarray(root_yaw, np.float64)
    check_shape("root_yaw", yaw, (t,))
    if t < 2:
        raise ShapeError(f"{t} frames; expected at least 2 for velocities", field="joint_positions")
    root = gp[:, root_index, :] * np.array([1.0, 0.0, 1.0])
    pos = rotate_y(gp - root[:, None, :], -yaw[:, None])
    vel = rotate_y(finite_difference(gp, float(fps)), -yaw[:, None])
    return np.concatenate([pos.reshape(t, j * 3), vel.reshape(t, j * 3)], axis=-1).astype(np.float32)


def normalization_stats(windows: Array, mask: Array | None = None, eps: float = 1e-3
                        ) -> tuple[Array, Array]:
    """Per-feature mean and std (D,) over windows (B, T, D) (masked frames excluded); std >= eps."""
    check_shape("windows", windows, (None, None, None))
    w = jnp.ones(windows.shape[:2]) if mask is None else jnp.asarray(mask, jnp.float32)
    n = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(windows * w[..., None], axis=(0, 1)) / n
    var = jnp.sum(((windows - mean) ** 2) * w[..., None], axis=(0, 1)) / n
    return mean, jnp.maximum(jnp.sqrt(var), eps)


# --------------------------------------------------------------------------------------- network

def init(key: Array, cfg: FMDEncoderConfig, input_mean: Array | None = None,
         input_std: Array | None = None) -> Params:
    """Parameters (dict). ``norm`` holds the frozen input statistics (D,) (zeros/ones by default).
    Built under one jit (eager init would compile every random op separately)."""
    mean = jnp.zeros((cfg.in_dim,)) if input_mean is None else jnp.asarray(input_mean, jnp.float32)
    std = jnp.ones((cfg.in_dim,)) if input_std is None else jnp.asarray(input_std, jnp.float32)
    check_shape("input_mean", mean, (cfg.in_dim,))
    check_shape("input_std", std, (cfg.in_dim,))
    return _init(key, cfg, mean, std)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _init(key: Array, cfg: FMDEncoderConfig, mean: Array, std: Array) -> Params:
    n_conv = len(cfg.channels)
    keys = jax.random.split(key, n_conv + 1 + len(cfg.heads))
    convs, norms = [], []
    c_in = cfg.in_dim
    for k, c_out in zip(keys[:n_conv], cfg.channels):
        convs.append(nn.conv1d_init(k, c_in, c_out, cfg.kernel))
        norms.append(nn.layer_norm_init(c_out))
        c_in = c_out
    return {
        "norm": {"mean": mean, "std": std},
        "convs": convs,
        "conv_norms": norms,
        "proj": nn.dense_init(keys[n_conv], c_in, cfg.embed_dim),
        "heads": [nn.dense_init(k, cfg.embed_dim, n) for k, n in zip(keys[n_conv + 1:], cfg.heads)],
    }


def _check_input(cfg: FMDEncoderConfig, x: Array, mask: Array | None) -> None:
    check_shape("x", x, (None, None, cfg.in_dim))
    if mask is not None:
        check_shape("mask", mask, tuple(x.shape[:2]))


@functools.partial(jax.jit, static_argnames=("cfg",))
def embed(params: Params, cfg: FMDEncoderConfig, x: Array, mask: Array | None = None) -> Array:
    """FMD features: x (B, T, D) root-frame windows, mask (B, T) valid frames -> (B, embed_dim)."""
    _check_input(cfg, x, mask)
    norm = jax.lax.stop_gradient(params["norm"])
    h = (x - norm["mean"]) / norm["std"]
    m = jnp.ones(x.shape[:2], h.dtype) if mask is None else jnp.asarray(mask, h.dtype)
    h = h * m[..., None]
    for conv, ln in zip(params["convs"], params["conv_norms"]):
        h = nn.layer_norm(ln, nn.elu(nn.conv1d(conv, h))) * m[..., None]
    pooled = jnp.sum(h, axis=1) / jnp.maximum(jnp.sum(m, axis=1, keepdims=True), 1.0)
    return nn.dense(params["proj"], pooled)


@functools.partial(jax.jit, static_argnames=("cfg", "train"))
def apply(params: Params, cfg: FMDEncoderConfig, x: Array, mask: Array | None = None, *,
          key: Array | None = None, train: bool = False) -> tuple[Array, list[Array]]:
    """Returns (embedding (B, embed_dim), [logits (B, n_classes) per head])."""
    e = embed(params, cfg, x, mask)
    h = nn.dropout(key, nn.elu(e), cfg.dropout, train=train)
    return e, [nn.dense(hp, h) for hp in params["heads"]]


@functools.partial(jax.jit, static_argnames=("cfg", "train"))
def loss_fn(params: Params, cfg: FMDEncoderConfig, x: Array, labels: Array, mask: Array | None = None,
            *, key: Array | None = None, train: bool = True) -> tuple[Array, dict[str, Array]]:
    """Mean softmax cross-entropy summed over heads. labels: (B, n_heads) int, -1 = unknown (ignored).
    Returns (loss, {"loss", "accuracy_<i>"}); accuracy over labelled samples of head i."""
    check_shape("labels", labels, (x.shape[0], len(cfg.heads)))
    _, logits = apply(params, cfg, x, mask, key=key, train=train)
    total = jnp.zeros(())
    aux: dict[str, Array] = {}
    for i, lg in enumerate(logits):
        y = labels[:, i]
        known = (y >= 0).astype(lg.dtype)
        ce = optax.softmax_cross_entropy_with_integer_labels(lg, jnp.maximum(y, 0))
        n = jnp.maximum(jnp.sum(known), 1.0)
        total = total + jnp.sum(ce * known) / n
        aux[f"accuracy_{i}"] = jnp.sum((jnp.argmax(lg, -1) == y) * known) / n
    aux["loss"] = total
    return total, aux


@functools.partial(jax.jit, static_argnames=("cfg",))
def predict(params: Params, cfg: FMDEncoderConfig, x: Array, mask: Array | None = None) -> Array:
    """Predicted class per head: (B, n_heads) int."""
    _, logits = apply(params, cfg, x, mask)
    return jnp.stack([jnp.argmax(lg, -1) for lg in logits], axis=-1)


def embed_in_batches(params: Params, cfg: FMDEncoderConfig, windows: Array, batch_size: int = 256
                     ) -> Array:
    """FMD features of many windows (N, T, D) -> (N, embed_dim), jitted, in fixed-size batches (the last
    one padded) so that one compilation serves any N."""
    check_shape("windows", windows, (None, None, cfg.in_dim))
    n = windows.shape[0]
    if n == 0:
        return jnp.zeros((0, cfg.embed_dim))
    def f(p, xb):
        return embed(p, cfg, xb)
    pad = (-n) % batch_size
    xs = jnp.concatenate([windows, jnp.zeros((pad,) + windows.shape[1:], windows.dtype)], axis=0)
    out = [f(params, xs[i:i + batch_size]) for i in range(0, n + pad, batch_size)]
    return jnp.concatenate(out, axis=0)[:n]


# ------------------------------------------------------------------------------------------------ data

def dataset_windows(ds, split: str | None = "train", *, seconds: float = 1.0, stride_seconds: float = 0.5,
                    keys: tuple[str, ...] = ("positions", "velocities"),
                    joints: tuple[int, ...] | list[int] | None = None,
                    names: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Windows and labels from a prepared dataset (``pomp_jax.motion.dataset.PreparedDataset``, or any
    object with ``fps``, ``clip_names(split)`` and ``clip(name, keys)``); ``names``: these clips instead of
    the split's.

    Each clip's root-frame ``keys`` arrays (F, J, 3), of the ``joints`` only when given, are flattened per
    frame to (F, D) and cut into windows
    of ``seconds`` every ``stride_seconds``. Returns windows (N, T, D) float32 and labels (N, 2) int32:
    the (content, style) ids of the window's first frame (-1 where unlabelled). Clips shorter than one
    window are skipped.
    """
    fps = float(ds.fps)
    t = window_frames(fps, seconds)
    stride = max(1, int(round(stride_seconds * fps)))
    xs, ys = [], []
    for name in ds.clip_names(split) if names is None else names:
        c = ds.clip(name, list(keys) + ["content", "style"])
        arrays = [np.asarray(c[k], np.float32) for k in keys]
        if joints is not None:
            if any(a.ndim != 3 or max(joints, default=-1) >= a.shape[1] for a in arrays):
                raise DatasetError(f"clip {name!r}: {[a.shape for a in arrays]} arrays, expected (F, J, 3) with "
                                   f"joints {list(joints)} inside J", field="joints")
            arrays = [a[:, list(joints)] for a in arrays]
        feats = np.concatenate([a.reshape(len(a), -1) for a in arrays], axis=1)
        f = feats.shape[0]
        if f < t:
            continue
        starts = np.arange(0, f - t + 1, stride)
        xs.append(feats[starts[:, None] + np.arange(t)[None, :]])
        ys.append(np.stack([np.asarray(c["content"])[starts], np.asarray(c["style"])[starts]], axis=1))
    if not xs:
        raise DatasetError(f"no clip of split {split!r} is at least {seconds} s ({t} frames) long",
                           field="split")
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.int32)


def num_classes(labels: np.ndarray) -> tuple[int, ...]:
    """Classes per head from integer labels (N, n_heads): max id + 1, at least 2."""
    return tuple(max(2, int(np.max(labels[:, i])) + 1) for i in range(labels.shape[1]))


def save_encoder(path: str | Path, params: Params, cfg: FMDEncoderConfig, meta: dict | None = None) -> None:
    """Atomic checkpoint (``pomp_jax.checkpoint``) with the config in the metadata."""
    m = dict(meta or {})
    m["fmd_encoder_config"] = dataclasses.asdict(cfg)
    checkpoint.save(path, params, m)


def load_encoder(path: str | Path) -> tuple[Params, FMDEncoderConfig, dict]:
    """(params, cfg, meta) from a checkpoint written by ``save_encoder``."""
    meta = checkpoint.load_meta(path)
    if "fmd_encoder_config" not in meta:
        raise PompInputError("not an FMD encoder checkpoint (no fmd_encoder_config in its metadata)",
                             path=path)
    c = dict(meta["fmd_encoder_config"])
    for k in ("heads", "channels", "joints"):
        if k in c:
            c[k] = tuple(int(v) for v in c[k])
    cfg = FMDEncoderConfig(**c)
    params, meta = checkpoint.load(path, init(jax.random.PRNGKey(0), cfg))
    return params, cfg, meta


__all__ = [
    "FMDEncoderConfig", "window_frames", "root_frame_features", "normalization_stats", "init", "embed", "apply",
    "loss_fn", "predict", "embed_in_batches", "dataset_windows", "num_classes", "save_encoder", "load_encoder",
]

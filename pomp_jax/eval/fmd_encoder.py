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

Everything is plain JAX: ``init(key, cfg, ...) -> params`` (a dict), ``apply``/``embed`` pure functions,
``make_train_step`` returns a jitted AdamW (optax) step.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pomp_jax import checkpoint, nn
from pomp_jax.errors import DatasetError, PompInputError, ShapeError, check_shape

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

def heading_yaw(forward) -> np.ndarray:
    """Yaw (rad) about +Y that turns +Z into the horizontal ``forward`` direction (..., 3)
    (``features.motion_features``'s convention). Host-side numpy."""
    f = np.asarray(forward, np.float64)
    return np.arctan2(f[..., 0], f[..., 2])


def root_frame_features(joint_positions, root_yaw, fps, root_index: int = 0) -> np.ndarray:
    """Per-frame encoder input (T, J*6) float32 from global joint positions (T, J, 3), metres, Y up.

    root_yaw: (T,) heading of the character (rad about +Y; 0 = facing +Z; see ``heading_yaw``).
    Positions: relative to the root projected on the ground (x, z of the root; y stays absolute
    height), rotated into the heading frame. Velocities: backward differences * fps (m/s), rotated into
    the heading frame; frame 0 repeats frame 1's velocity. The same arithmetic as the dataset's
    ``positions`` / ``velocities`` (``features.rotate_y``, ``features.finite_difference``), so windows of
    generated motion and ``dataset_windows`` are comparable. Host-side numpy (float64 math).
    """
    from pomp_jax.motion.features import finite_difference, rotate_y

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


def sliding_windows(features: Array, window: int, stride: int) -> Array:
    """(F, D) -> (N, window, D) windows starting every ``stride`` frames (the tail that does not fill a
    window is dropped). Host-side helper (shapes depend on F)."""
    check_shape("features", features, (None, None))
    f = features.shape[0]
    if f < window:
        raise ShapeError(f"{f} frames, shorter than one window of {window}", field="features")
    starts = jnp.arange(0, f - window + 1, stride)
    idx = starts[:, None] + jnp.arange(window)[None, :]
    return features[idx]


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


def decay_mask(params: Params) -> Params:
    """Weight decay only on conv/dense kernels (not biases, layer norms or the frozen input stats)."""
    def mask_for(path, _leaf):
        names = [getattr(p, "key", None) for p in path]
        return names[-1] == "w" and "norm" not in names
    return jax.tree_util.tree_map_with_path(mask_for, params)


def make_optimizer(learning_rate: float | optax.Schedule = 1e-3, weight_decay: float = 1e-4
                   ) -> optax.GradientTransformation:
    """AdamW with decay on kernels only; the frozen ``norm`` entries get zero gradient and no decay."""
    return optax.adamw(learning_rate, weight_decay=weight_decay, mask=decay_mask)


def make_train_step(cfg: FMDEncoderConfig, optimizer: optax.GradientTransformation) -> Callable:
    """Jitted ``step(params, opt_state, key, x, labels, mask) -> (params, opt_state, metrics)``."""

    @jax.jit
    def step(params, opt_state, key, x, labels, mask=None):
        (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, cfg, x, labels, mask, key=key, train=True)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, aux

    return step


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


# ------------------------------------------------------------------------------- data and training

def dataset_windows(ds, split: str | None = "train", *, seconds: float = 1.0, stride_seconds: float = 0.5,
                    keys: tuple[str, ...] = ("positions", "velocities"),
                    joints: tuple[int, ...] | list[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Windows and labels from a prepared dataset (``pomp_jax.motion.dataset.PreparedDataset``, or any
    object with ``fps``, ``clip_names(split)`` and ``clip(name, keys)``).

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
    for name in ds.clip_names(split):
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


def accuracy(params: Params, cfg: FMDEncoderConfig, windows: np.ndarray, labels: np.ndarray,
             batch_size: int = 512) -> list[float]:
    """Per-head accuracy over labelled windows (labels -1 excluded); NaN for a head with no labels."""
    preds = []
    for i in range(0, len(windows), batch_size):
        preds.append(np.asarray(predict(params, cfg, jnp.asarray(windows[i:i + batch_size]))))
    pred = np.concatenate(preds)
    out = []
    for h in range(labels.shape[1]):
        known = labels[:, h] >= 0
        out.append(float(np.mean(pred[known, h] == labels[known, h])) if known.any() else float("nan"))
    return out


def train_encoder(windows: np.ndarray, labels: np.ndarray, cfg: FMDEncoderConfig, *, epochs: int = 20,
                  batch_size: int = 256, learning_rate: float = 1e-3, weight_decay: float = 1e-4,
                  seed: int = 0, val: tuple[np.ndarray, np.ndarray] | None = None,
                  progress: bool = False, checkpoint_path: str | Path | None = None) -> tuple[Params, list[dict]]:
    """Train the encoder on windows (N, T, D) with labels (N, n_heads); input statistics from ``windows``.

    Runs ``pomp_jax.training.fit`` (AdamW with cosine warm restarts, exact resume from ``checkpoint_path``);
    the frozen input statistics are excluded from the update. Returns (params, history) with one record per
    epoch (``loss``, ``accuracy_<i>`` of the last batch, ``val_error_head0`` = 1 - validation accuracy of the
    first head when ``val`` is given) and, on the last record, ``val_accuracy`` of every head.
    """
    from pomp_jax.optim import OptimConfig
    from pomp_jax.training import TrainConfig, fit

    check_shape("windows", windows, (None, None, cfg.in_dim))
    check_shape("labels", labels, (windows.shape[0], len(cfg.heads)))
    mean, std = normalization_stats(jnp.asarray(windows))
    params = init(jax.random.PRNGKey(seed), cfg, mean, std)
    trainable = jax.tree_util.tree_map_with_path(
        lambda path, _: "norm" not in [getattr(p, "key", None) for p in path], params)

    def train_loss(p, batch, key):
        return loss_fn(p, cfg, batch["x"], batch["labels"], None, key=key, train=True)

    def val_error(p, batch):  # fit minimises; report 1 - accuracy of the first head as the validation loss
        _, logits = apply(p, cfg, batch["x"])
        return 1.0 - jnp.mean(jnp.argmax(logits[0], -1) == batch["labels"][:, 0])

    tcfg = TrainConfig(epochs=epochs, batch_size=batch_size, seed=seed, progress=progress,
                       optim=OptimConfig(lr=learning_rate, weight_decay=weight_decay))
    val_data = None if val is None else {"x": np.asarray(val[0]), "labels": np.asarray(val[1])}
    res = fit(train_loss, params, {"x": np.asarray(windows), "labels": np.asarray(labels)}, tcfg,
              val_data=val_data, eval_fn=val_error if val is not None else None,
              checkpoint_path=checkpoint_path, trainable=trainable)
    history = [{"epoch": h["epoch"], "loss": h["train_loss"],
                **({"val_error_head0": h["val_loss"]} if val is not None else {}),
                **{k: v for k, v in h.items() if k.startswith("accuracy_")}} for h in res.history]
    if val is not None and history:
        history[-1]["val_accuracy"] = accuracy(res.params, cfg, *val)
    return res.params, history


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


# ------------------------------------------------------------------------------------------------ CLI

def add_fmd_encoder_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``pomp fmd-encoder DATASET OUT``."""
    parser.add_argument("dataset", help="prepared dataset folder (pomp prepare)")
    parser.add_argument("out", help="checkpoint to write (.npz)")
    parser.add_argument("--seconds", type=float, default=1.0, help="window length in seconds (default 1)")
    parser.add_argument("--stride-seconds", type=float, default=0.25, help="window stride in seconds")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--weight-decay", type=float, default=1e-4)
    parser.add_argument("--embed-dim", type=int, default=128)
    parser.add_argument("--channels", type=int, nargs="+", default=[128, 128, 256],
                        help="conv widths (default 128 128 256)")
    parser.add_argument("--kernel", type=int, default=5, help="conv kernel in frames (odd)")
    parser.add_argument("--seed", type=int, default=0)


def cmd_fmd_encoder(args: argparse.Namespace) -> int:
    """Train the FMD encoder on a prepared dataset's train split (content and style heads), report the
    validation accuracy, save the checkpoint."""
    from pomp_jax.motion.canonical import body_joints
    from pomp_jax.motion.dataset import PreparedDataset

    ds = PreparedDataset(args.dataset)
    sk = ds.skeleton()
    joints = tuple(body_joints(sk))
    left_out = [sk.names[j] for j in range(len(sk.names)) if j not in joints]
    if left_out:
        print(f"features of {len(joints)} body joints; left out (above the root-motion joint): {left_out}")
    x, y = dataset_windows(ds, "train", seconds=args.seconds, stride_seconds=args.stride_seconds, joints=joints)
    try:
        val = dataset_windows(ds, "val", seconds=args.seconds, stride_seconds=args.stride_seconds, joints=joints)
    except DatasetError:
        val = None
    vocab = ds.vocab
    heads = tuple(max(2, len(vocab.get(k, [])), h) for k, h in zip(("content", "style"), num_classes(y)))
    cfg = FMDEncoderConfig(in_dim=x.shape[2], heads=heads, channels=tuple(args.channels),
                           kernel=args.kernel, embed_dim=args.embed_dim, window_seconds=args.seconds,
                           joints=joints)
    print(f"{len(x)} training windows of {x.shape[1]} frames x {x.shape[2]} features; heads {heads}")
    params, hist = train_encoder(x, y, cfg, epochs=args.epochs, batch_size=args.batch_size,
                                 learning_rate=args.lr, weight_decay=args.weight_decay, seed=args.seed,
                                 val=val, progress=True)
    save_encoder(args.out, params, cfg, {"dataset": str(args.dataset), "history": hist, "fps": ds.fps})
    last = hist[-1]
    print(f"saved {args.out}: loss {last['loss']:.4f}" +
          (f", val accuracy (content, style) {last['val_accuracy']}" if "val_accuracy" in last else ""))
    return 0


__all__ = [
    "FMDEncoderConfig", "window_frames", "heading_yaw", "root_frame_features", "sliding_windows",
    "normalization_stats", "init", "embed", "apply", "loss_fn", "decay_mask", "make_optimizer",
    "make_train_step", "predict", "embed_in_batches", "dataset_windows", "num_classes", "accuracy",
    "train_encoder", "save_encoder", "load_encoder", "add_fmd_encoder_arguments", "cmd_fmd_encoder",
]

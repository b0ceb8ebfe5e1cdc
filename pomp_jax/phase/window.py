"""Velocity windows for the PAE, normalisation statistics, the inference window of a simulated character
(POMP section 3.4) and the phase variables read off one window (section 3.1).

Frame counts are derived from seconds and ``fps``: a window of ``window_seconds`` has H = round(window *
fps / 2) frames either side of its centre frame, T = 2H + 1 (121 at 60 fps for 2 s). Feature layout of a
window row: joint-major, then x, y, z (feature 3 j + axis).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError, ShapeError, check_shape
from pomp_jax.phase.pae import PAEConfig, Params, pae_encode, phase_encoding

STD_FLOOR = 1e-5          # std floor of the velocity statistics (constant features normalise to 0)


def half_frames(fps: float, seconds: float) -> int:
    """Frames on each side of a window's centre: round(seconds * fps / 2)."""
    if not fps > 0 or not seconds > 0:
        raise PompInputError(f"fps and seconds must be > 0, got {fps}, {seconds}", field="fps")
    return int(round(seconds * fps / 2.0))


def velocity_windows(joint_velocities: jax.Array, fps: float, window_seconds: float = 2.0,
                     frames: Sequence[int] | jax.Array | None = None) -> jax.Array:
    """Windows centred on every frame (or on ``frames``): (F, J, 3) root-frame joint velocities -> (F, T, 3J).

    NumPy input gives a NumPy result (host-side data preparation, no compilation); a JAX array (or tracer)
    gives a JAX result, so the function also works under jit.

    The clip is edge-padded (first / last frame repeated H times) so every frame, including the first and
    last H, gets a full window; a velocity held constant is the least surprising continuation for a PAE
    (zero padding would look like a sudden stop, reflection like a reversal of motion).
    """
    xp = jnp if isinstance(joint_velocities, jax.Array) else np      # numpy in -> numpy out (host prep)
    v = xp.asarray(joint_velocities)
    check_shape("joint_velocities", v, (None, None, 3))
    n, j = v.shape[0], v.shape[1]
    if n == 0:
        raise ShapeError("zero frames", field="joint_velocities")
    h = half_frames(fps, window_seconds)
    flat = v.reshape(n, 3 * j)
    padded = xp.concatenate([xp.repeat(flat[:1], h, axis=0), flat, xp.repeat(flat[-1:], h, axis=0)])
    if frames is None:
        centres = xp.arange(n)
    else:
        if np.size(frames) and (np.min(frames) < 0 or np.max(frames) >= n):
            raise PompInputError(f"frames must lie in [0, {n}), got {np.min(frames)}..{np.max(frames)}",
                                 field="frames")
        centres = xp.asarray(frames, dtype=np.int32)
    idx = centres[:, None] + xp.arange(2 * h + 1)[None, :]           # padded index of frame c - h + k
    return padded[idx]


def velocity_stats(joint_velocities: jax.Array | Sequence[jax.Array]) -> dict[str, np.ndarray]:
    """Per-feature mean and std over all frames of one or several clips (F, J, 3) -> {mean, std}: (3J,).

    std is floored at 1e-5 so constant features (a joint that never moves) normalise to 0, not NaN.
    """
    clips = [joint_velocities] if hasattr(joint_velocities, "shape") else list(joint_velocities)
    if not clips:
        raise PompInputError("no clips given", field="joint_velocities")
    rows = []
    for i, c in enumerate(clips):
        c = np.asarray(c, dtype=np.float64)
        check_shape(f"joint_velocities[{i}]", c, (None, None, 3))
        rows.append(c.reshape(c.shape[0], -1))
    widths = {r.shape[1] for r in rows}
    if len(widths) != 1:
        raise ShapeError(f"clips disagree on the joint count: {sorted(w // 3 for w in widths)}",
                         field="joint_velocities")
    x = np.concatenate(rows)
    return {"mean": x.mean(0).astype(np.float32),
            "std": np.maximum(x.std(0), STD_FLOOR).astype(np.float32)}


def normalise(windows: jax.Array, stats: dict) -> jax.Array:
    """(..., 3J) -> (x - mean) / std."""
    return (windows - stats["mean"]) / stats["std"]


def denormalise(windows: jax.Array, stats: dict) -> jax.Array:
    return windows * stats["std"] + stats["mean"]


@dataclass(frozen=True)
class InferenceWindowConfig:
    """How the inference window of a simulated character is assembled (all counts from seconds).

    artificial_seconds: span of the extrapolated frames (1/3 s -> 20 frames at 60 fps; the paper's "human
    response latency" of about 0.3 s). mode: "hold" applies the residual acceleration unchanged to every
    artificial frame (the paper's reading); "fade" ramps it linearly to zero so the window joins the target
    frames without a step.
    """

    fps: float
    window_seconds: float = 2.0
    artificial_seconds: float = 1.0 / 3.0
    mode: str = "hold"

    def __post_init__(self) -> None:
        if self.mode not in ("hold", "fade"):
            raise ValueError(f"mode must be 'hold' or 'fade', got {self.mode!r}")
        if self.artificial_frames > self.half_frames:
            raise ValueError("artificial_seconds exceeds half the window")

    @property
    def half_frames(self) -> int:
        return half_frames(self.fps, self.window_seconds)

    @property
    def artificial_frames(self) -> int:
        return int(round(self.artificial_seconds * self.fps))

    @property
    def target_frames(self) -> int:
        return self.half_frames - self.artificial_frames

    @property
    def num_frames(self) -> int:
        return 2 * self.half_frames + 1


def inference_window(cfg: InferenceWindowConfig, sim_past: jax.Array, target_now: jax.Array,
                     target_future: jax.Array) -> jax.Array:
    """The window centred on the current frame i of a simulated character: (T, 3J).

    sim_past: (P, J, 3) simulated velocities ending at frame i (the last row is frame i); if P < H + 1 the
    earliest row is repeated in front, if P > H + 1 only the last H + 1 rows are used.
    target_now: (J, 3) the target (kinematic) velocity of frame i.
    target_future: (N >= H, J, 3) target velocities of frames i+1 .. i+N (only the first H are used).

    Rows: H + 1 simulated frames (i-H .. i), K artificial frames (i+1 .. i+K), H - K target frames
    (i+K+1 .. i+H); at 60 fps and 2 s: 61 + 20 + 40 = 121. Residual acceleration
    da = (v_sim_i - v_target_i) / dt, the acceleration the simulator added on top of the target in the last
    step. Artificial frame i+k = v_target_{i+k} + w_k da dt: one explicit Euler step of da from the target
    velocity of that frame, w_k = 1 ("hold") or 1 - k / (K + 1) ("fade").
    """
    H, K = cfg.half_frames, cfg.artificial_frames
    sp, tn, tf = jnp.asarray(sim_past), jnp.asarray(target_now), jnp.asarray(target_future)
    check_shape("sim_past", sp, (None, None, 3))
    J = sp.shape[1]
    check_shape("target_now", tn, (J, 3))
    check_shape("target_future", tf, (None, J, 3))
    if sp.shape[0] < 1:
        raise ShapeError("sim_past has zero frames", field="sim_past")
    if tf.shape[0] < H:
        raise ShapeError(f"target_future has {tf.shape[0]} frames, needs at least {H} "
                         f"({cfg.window_seconds / 2} s at {cfg.fps} fps)", field="target_future")
    if sp.shape[0] < H + 1:
        sp = jnp.concatenate([jnp.repeat(sp[:1], H + 1 - sp.shape[0], axis=0), sp])
    past = sp[-(H + 1):]
    dt = 1.0 / cfg.fps
    residual_acc = (past[-1] - tn) / dt                                    # (J, 3)  m/s^2
    k = jnp.arange(1, K + 1, dtype=past.dtype)
    w = jnp.ones_like(k) if cfg.mode == "hold" else 1.0 - k / (K + 1)
    artificial = tf[:K] + w[:, None, None] * residual_acc * dt
    window = jnp.concatenate([past, artificial, tf[K:H]])
    return window.reshape(cfg.num_frames, 3 * J)


def wrap_cycles(s: jax.Array) -> jax.Array:
    """Phase in cycles wrapped to [-1/2, 1/2)."""
    return jnp.mod(s + 0.5, 1.0) - 0.5


def shifted_phase(s: jax.Array, f: jax.Array, tau: jax.Array) -> jax.Array:
    """Phase shift of the window centred tau seconds away: s(tau) = s - f tau (cycles, not wrapped).

    s, f: (..., C) shift (cycles) and frequency (Hz) of the centre window; tau: (S,) seconds -> (..., S, C).
    """
    return s[..., None, :] - f[..., None, :] * tau[:, None]


def phase_variables(params: Params, cfg: PAEConfig, window_or_batch: jax.Array) -> dict[str, jax.Array]:
    """Phase variables of the POMP motion representation from one window per character.

    window_or_batch: (T, 3J) or (B, T, 3J), already normalised like the PAE's training windows.
    The PAE is evaluated once on the window; the phase at a trajectory sample tau seconds from the centre is
    the parameterised latent's phase there: the latent a sin(2 pi (f (t + tau) - s)) + b of the window
    centred at tau has shift s(tau) = s - f tau (a, f, b held). Samples: cfg.trajectory_samples points,
    evenly spread over [-H/fps, H/fps] (every 1/6 s for 13 samples over 2 s).

    Returns dict (leading B only for a batch):
      input: (B, 2 C S) flattened from pe (B, S, C, 2)  -- the paper's p_{i} in R^{2 C (L+1)}
      output: (B, 5 C S_f) flattened from (B, S_f, C, [pe_x, pe_y, f, a, b]) for the S_f = S // 2 + 1
              samples with tau >= 0 -- the paper's future-half phase variables in R^{5 C (L/2+1)}
      pe (B, S, C, 2), s (B, S, C) wrapped to [-1/2, 1/2), a, f, b (B, C), offsets (S,) seconds.
    """
    x = jnp.asarray(window_or_batch)
    single = x.ndim == 2
    enc = pae_encode(params, cfg, x[None] if single else x)
    tau = cfg.sample_offsets()                                             # (S,)
    a, f, b = enc["a"], enc["f"], enc["b"]
    s = wrap_cycles(shifted_phase(enc["s"], f, tau))                      # (B, S, C)
    pe = phase_encoding(a[:, None, :], s)                                  # (B, S, C, 2)
    S = cfg.trajectory_samples
    first_future = (S - 1) // 2
    n_future = S - first_future
    bc = lambda v: jnp.broadcast_to(v[:, None, :, None], (v.shape[0], n_future, v.shape[1], 1))
    future = jnp.concatenate([pe[:, first_future:], bc(f), bc(a), bc(b)], axis=-1)   # (B, S_f, C, 5)
    B = pe.shape[0]
    out = {"input": pe.reshape(B, -1), "output": future.reshape(B, -1), "pe": pe, "s": s,
           "a": a, "f": f, "b": b}
    if single:
        out = {k: v[0] for k, v in out.items()}
    out["offsets"] = tau
    return out


def encode_frames(params: Params, cfg: PAEConfig, windows: np.ndarray, batch_size: int = 1024
                  ) -> dict[str, np.ndarray]:
    """PAE phase parameters of many windows in chunks: (N, T, 3J) -> {a, f, b, s}: (N, C) numpy."""
    parts = _chunked(_params_jit, params, cfg, windows, batch_size)
    return {k: np.concatenate([p[k] for p in parts]) for k in ("a", "f", "b", "s")}


def _bucket(n: int, batch_size: int) -> int:
    """Padded chunk length: the next power of two >= n (at least 64), at most ``batch_size``."""
    return min(batch_size, max(64, 1 << max(0, n - 1).bit_length()))


def _chunked(fn, params: Params, cfg: PAEConfig, windows: np.ndarray, batch_size: int) -> list[dict]:
    """fn(params, cfg, chunk) over chunks of ``batch_size`` windows, each padded (last window repeated) to a
    bucketed length, so clips of many lengths reuse a handful of compiled shapes instead of one per length."""
    out = []
    for i in range(0, len(windows), batch_size):
        x = np.asarray(windows[i:i + batch_size])
        m = len(x)
        size = _bucket(m, batch_size)
        if size > m:
            x = np.concatenate([x, np.repeat(x[-1:], size - m, axis=0)])
        out.append({k: np.asarray(v)[:m] for k, v in fn(params, cfg, jnp.asarray(x)).items()})
    return out


_params_jit = jax.jit(lambda p, cfg, x: {k: v for k, v in pae_encode(p, cfg, x).items() if k != "latent"},
                      static_argnums=1)
_phase_io_jit = jax.jit(lambda p, cfg, x: {k: v for k, v in phase_variables(p, cfg, x).items()
                                           if k in ("input", "output")}, static_argnums=1)


def clip_phase_features(params: Params, cfg: PAEConfig, stats: dict, joint_velocities: np.ndarray, *,
                        mode: str = "exact", batch_size: int = 1024) -> dict[str, np.ndarray]:
    """Phase variables for every frame of a clip: (F, J, 3) root-frame velocities ->
    {"phase_input": (F, 2 C S), "phase_output": (F, 5 C S_f)} (layouts as ``phase_variables``).

    mode "exact" (offline, default): the phase at sample tau of frame i is read from the window really
    centred on frame i + tau fps (clamped to the clip), 13 windows' worth of information per frame.
    mode "parameterised": ``phase_variables`` of frame i's window alone (what the closed loop can do).
    """
    if mode not in ("exact", "parameterised"):
        raise PompInputError(f"mode must be 'exact' or 'parameterised', got {mode!r}", field="mode")
    v = np.asarray(joint_velocities, np.float32)
    windows = np.asarray(normalise(velocity_windows(v, cfg.fps, cfg.window_seconds), stats))
    n = len(windows)
    if mode == "parameterised":
        parts = _chunked(_phase_io_jit, params, cfg, windows, batch_size)
        return {"phase_input": np.concatenate([p["input"] for p in parts]),
                "phase_output": np.concatenate([p["output"] for p in parts])}
    e = encode_frames(params, cfg, windows, batch_size)
    offsets = np.rint(np.asarray(cfg.sample_offsets()) * cfg.fps).astype(int)          # (S,) frames
    idx = np.clip(np.arange(n)[:, None] + offsets[None, :], 0, n - 1)                   # (F, S)
    a, f, b, s = (e[k][idx] for k in ("a", "f", "b", "s"))                              # (F, S, C)
    pe = np.asarray(phase_encoding(jnp.asarray(a), jnp.asarray(s)))                     # (F, S, C, 2)
    first = (cfg.trajectory_samples - 1) // 2
    future = np.concatenate([pe[:, first:], f[:, first:, :, None], a[:, first:, :, None],
                             b[:, first:, :, None]], axis=-1)
    return {"phase_input": pe.reshape(n, -1).astype(np.float32),
            "phase_output": future.reshape(n, -1).astype(np.float32)}

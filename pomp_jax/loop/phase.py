"""The loop's phase helpers: the predicted phase (no phase module), the phase-locked filter, the PAE-decoded
future targets of the inference window (paper sec. 3.4)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pomp_jax.loop.types import LoopConfig, LoopModels
from pomp_jax.motion.rotations import TWO_PI
from pomp_jax.phase.pae import pae_decode, phase_encoding
from pomp_jax.phase.window import shifted_phase, wrap_cycles


def phase_from_prediction(cfg: LoopConfig, phase_out: jax.Array) -> jax.Array:
    """p_i (2 C S) from y's own predicted phase variables (use_phase_module=False; module doc, step 7)."""
    lay = cfg.layout
    s_n, c = lay.trajectory_samples, lay.phase_channels
    fut = phase_out.reshape(lay.future_samples, c, 5)
    pe_x, pe_y, f, a = fut[0, :, 0], fut[0, :, 1], fut[0, :, 2], fut[0, :, 3]
    s0 = safe_atan2(pe_y, pe_x) / TWO_PI
    half = s_n // 2
    tau = -jnp.arange(half, 0, -1, dtype=jnp.float32) * cfg.trajectory_spacing_s        # past samples, s
    s = shifted_phase(s0, f, tau)                                                      # (half, C)
    past = phase_encoding(jnp.broadcast_to(a, s.shape), s)                             # (half, C, 2)
    return jnp.concatenate([past, fut[:, :, :2]]).reshape(-1)


def phase_from_params(params: jax.Array, offsets: jax.Array) -> jax.Array:
    """p (2 C S) from the centre window's per-channel (a, f Hz, s cycles) (C, 3) at sample offsets (S,) s:
    s(tau) = s - f tau, pe = (a cos 2 pi s, a sin 2 pi s) (``phase.window.phase_variables``; the shift is not
    wrapped)."""
    a, f, s = params[:, 0], params[:, 1], params[:, 2]
    shifts = shifted_phase(s, f, offsets)                                           # (S, C)
    return phase_encoding(jnp.broadcast_to(a, shifts.shape), shifts).reshape(-1)


def smooth_phase(pem: jax.Array, prev: jax.Array, first: jax.Array, beta: float, fps: float) -> jax.Array:
    """Phase-locked filter of the PEM's (a, f, s) (C, 3) (``phase_smoothing``): the previous frame's shift is
    advanced by its frequency over 1 / fps (the window one frame later has s - f / fps), then moved
    (1 - beta) of the wrapped way to the PEM's; a and f are low-passed with the same gain. ``first``: the
    PEM's parameters as they are (no previous frame)."""
    k = 1.0 - beta
    s_pred = prev[:, 2] - prev[:, 1] / fps
    s = wrap_cycles(s_pred + k * wrap_cycles(pem[:, 2] - s_pred))
    af = prev[:, :2] + k * (pem[:, :2] - prev[:, :2])
    out = jnp.concatenate([af, s[:, None]], axis=-1)
    return jnp.where(first, pem, out)


def safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    ok = x * x + y * y > 1e-20
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def future_targets(models: LoopModels, phase_out: jax.Array, target_now: jax.Array) -> jax.Array:
    """Target velocities (H, J, 3) of frames i+1 .. i+H for the inference window."""
    cfg = models.config
    h, j = cfg.window.half_frames, cfg.layout.num_joints
    if cfg.future_targets == "hold":
        return jnp.broadcast_to(target_now, (h, j, 3))
    c = cfg.layout.phase_channels
    fut = phase_out.reshape(cfg.layout.future_samples, c, 5)[0]                      # centre sample (C, 5)
    s = safe_atan2(fut[:, 1], fut[:, 0]) / TWO_PI
    win = pae_decode(models.pae, cfg.pae, fut[None, :, 3], fut[None, :, 2], fut[None, :, 4], s[None])[0]
    ph = cfg.pae.half_frames
    rows = win[ph + 1: ph + 1 + h] * models.pae_stats["std"] + models.pae_stats["mean"]
    if rows.shape[0] < h:                                   # PAE window shorter than the inference window
        rows = jnp.concatenate([rows, jnp.broadcast_to(rows[-1:], (h - rows.shape[0],) + rows.shape[1:])])
    return rows.reshape(h, j, 3)

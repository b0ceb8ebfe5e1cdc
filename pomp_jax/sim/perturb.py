"""Perturbations usable inside the jitted loop, applied through MuJoCo's ``xfrc_applied``.

``Pushes``: a force and torque (canonical frame, N and N m) on a body during frames [start, stop); an
impulse J (N s) over n frames is the force J / (n * frame_dt) (see ``impulse``). ``Pull``: a spring force
k * (target - body position), norm-bounded by ``max_force``, on e.g. an end effector toward a canonical
target position. Body ids are MuJoCo body ids (``Sim.body_id(joint_name)``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.sim.character import C2M


class Pushes(NamedTuple):
    body: jax.Array     # (P,) int32
    start: jax.Array    # (P,) int32 first frame
    stop: jax.Array     # (P,) int32 frame after the last
    force: jax.Array    # (P, 3) N, canonical
    torque: jax.Array   # (P, 3) N m, canonical


class Pull(NamedTuple):
    body: jax.Array       # (K,) int32
    target: jax.Array     # (K, 3) canonical world position, m
    stiffness: jax.Array  # (K,) N/m
    max_force: jax.Array  # (K,) N
    active: jax.Array     # (K,) bool


def no_pushes() -> Pushes:
    z = jnp.zeros((0,), jnp.int32)
    return Pushes(z, z, z, jnp.zeros((0, 3)), jnp.zeros((0, 3)))


def impulse(body: int, frame: int, impulse_ns, frame_dt: float, frames: int = 1) -> Pushes:
    """One push delivering ``impulse_ns`` (3,) N s (canonical) over ``frames`` frames from ``frame``."""
    f = jnp.asarray(impulse_ns, jnp.float32) / (frames * frame_dt)
    return Pushes(jnp.array([body], jnp.int32), jnp.array([frame], jnp.int32),
                  jnp.array([frame + frames], jnp.int32), f[None], jnp.zeros((1, 3)))


def residual_scale(pushes: Pushes | None, frame: jax.Array, recover_frames: int, scale: float) -> jax.Array:
    """() multiplier of the residual root force / torque limits on ``frame``: ``scale`` from the first frame of
    any non-zero push until ``recover_frames`` after its last, else 1. This is the perturbed training
    episodes' protocol (``perturb_replay``: the replay's bound until the bump, ``free_root_bound`` 0.3 of it
    after), so a push meets the body the kinematic module learnt its bump reactions from."""
    one = jnp.ones((), jnp.float32)
    if pushes is None or pushes.body.shape[0] == 0 or scale == 1.0:
        return one
    hit = (jnp.sum(jnp.abs(pushes.force), -1) + jnp.sum(jnp.abs(pushes.torque), -1)) > 0
    on = hit & (frame >= pushes.start) & (frame < pushes.stop + recover_frames)
    return jnp.where(jnp.any(on), jnp.float32(scale), one)


def residual_scale_np(pushes: Pushes | None, frame: int, recover_frames: int, scale: float) -> float:
    """``residual_scale`` in numpy for ONE character (C MuJoCo host loop)."""
    if pushes is None or np.shape(pushes.body)[0] == 0 or scale == 1.0:
        return 1.0
    hit = (np.abs(np.asarray(pushes.force)).sum(-1) + np.abs(np.asarray(pushes.torque)).sum(-1)) > 0
    on = hit & (frame >= np.asarray(pushes.start)) & (frame < np.asarray(pushes.stop) + recover_frames)
    return float(scale) if bool(np.any(on)) else 1.0


def xfrc(nbody: int, frame: jax.Array, xpos: jax.Array, pushes: Pushes | None, pull: Pull | None) -> jax.Array:
    """(nbody, 6) MuJoCo-frame force/torque for the current frame; xpos (nbody, 3) MuJoCo body positions."""
    out = jnp.zeros((nbody, 6), xpos.dtype)
    c2m = jnp.asarray(C2M, xpos.dtype)
    if pushes is not None and pushes.body.shape[0] > 0:
        on = ((frame >= pushes.start) & (frame < pushes.stop)).astype(xpos.dtype)[:, None]
        w = jnp.concatenate([pushes.force @ c2m.T, pushes.torque @ c2m.T], -1) * on
        out = out.at[pushes.body].add(w)
    if pull is not None and pull.body.shape[0] > 0:
        tgt = pull.target @ c2m.T
        f = pull.stiffness[:, None] * (tgt - xpos[pull.body])
        n = jnp.linalg.norm(f, axis=-1, keepdims=True)
        f = f * jnp.minimum(1.0, pull.max_force[:, None] / jnp.maximum(n, 1e-9))
        f = f * pull.active[:, None]
        out = out.at[pull.body, 0:3].add(f)
    return out


def xfrc_np(nbody: int, frame: int, xpos: np.ndarray, pushes: Pushes | None, pull: Pull | None) -> np.ndarray:
    """``xfrc`` in numpy for ONE character (C MuJoCo, ``pomp_jax.realtime``): (nbody, 6) float64."""
    out = np.zeros((nbody, 6))
    if pushes is not None and np.shape(pushes.body)[0] > 0:
        body = np.asarray(pushes.body)
        on = ((frame >= np.asarray(pushes.start)) & (frame < np.asarray(pushes.stop))).astype(np.float64)[:, None]
        w = np.concatenate([np.asarray(pushes.force, np.float64) @ C2M.T,
                            np.asarray(pushes.torque, np.float64) @ C2M.T], -1) * on
        np.add.at(out, body, w)
    if pull is not None and np.shape(pull.body)[0] > 0:
        body = np.asarray(pull.body)
        f = np.asarray(pull.stiffness, np.float64)[:, None] * (np.asarray(pull.target, np.float64) @ C2M.T
                                                                - xpos[body])
        n = np.linalg.norm(f, axis=-1, keepdims=True)
        f = f * np.minimum(1.0, np.asarray(pull.max_force, np.float64)[:, None] / np.maximum(n, 1e-9))
        f = f * np.asarray(pull.active, np.float64)[:, None]
        np.add.at(out[:, 0:3], body, f)
    return out

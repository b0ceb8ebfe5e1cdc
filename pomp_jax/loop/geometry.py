"""Root-frame geometry of the loop: yaw rotations, root advance, world joint positions, facing, ring buffers."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pomp_jax.motion.rotations import TWO_PI
from pomp_jax.motion.skeleton import forward_kinematics
from pomp_jax.motion.types import Skeleton
from pomp_jax.sim.pose import Pose


def rotate_xz(v: jax.Array, yaw: jax.Array) -> jax.Array:
    """Rotate (x, z) vectors (..., 2) about +Y by yaw (the 2D form of ``features.rotate_y``)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, z = v[..., 0], v[..., 1]
    return jnp.stack([c * x + s * z, -s * x + c * z], axis=-1)


def rotate_y(v: jax.Array, yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


def heading(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.sin(yaw), jnp.cos(yaw)], axis=-1)


def wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.mod(a + jnp.pi, TWO_PI) - jnp.pi


def advance_root(pos: jax.Array, yaw: jax.Array, d: jax.Array, fps: float) -> tuple[jax.Array, jax.Array]:
    """Root frame (pos (2,), yaw ()) advanced one frame by d = (v_x, v_z, yaw rate) in its own frame."""
    return pos + rotate_xz(d[:2], yaw) / fps, wrap_angle(yaw + d[2] / fps)


def world_positions(skeleton: Skeleton, pose: Pose, root: int) -> jax.Array:
    """World joint positions (..., J, 3) of a Pose (..., root joint at pose.root_pos; joints above it
    identity)."""
    rot = jnp.asarray(pose.rotations)
    trans = jnp.broadcast_to(jnp.asarray(skeleton.offsets, rot.dtype), rot.shape[:-1] + (3,))
    _, gp = forward_kinematics(skeleton, rot, trans)
    return gp - gp[..., root:root + 1, :] + jnp.asarray(pose.root_pos, rot.dtype)[..., None, :]


def facing_yaw(world_positions: jax.Array, pairs: tuple[tuple[int, int], ...]) -> jax.Array:
    """Yaw of the horizontal normal of the summed left-right vectors (``features.facing_directions``,
    unsmoothed); 0 where undefined."""
    across = sum(world_positions[l] - world_positions[r] for l, r in pairs)
    fx, fz = -across[2], across[0]                     # cross(across, +Y), horizontal part
    ok = fx * fx + fz * fz > 1e-12
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, fx, 0.0), jnp.where(ok, fz, 1.0)), 0.0)


def ring_write(buf: jax.Array, idx: jax.Array, value: jax.Array) -> tuple[jax.Array, jax.Array]:
    return buf.at[idx].set(value), (idx + 1) % buf.shape[0]


def ring_ordered(buf: jax.Array, idx: jax.Array) -> jax.Array:
    """Oldest first (idx is the next write slot, i.e. the oldest entry)."""
    return jnp.roll(buf, -idx, axis=0)

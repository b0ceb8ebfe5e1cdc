"""Detect characters whose state turned NaN/Inf or exploded, and reset them from their last good state.

``guarded_step`` wraps ``sim_step`` for ONE character (vmap it for a batch): when the new state is bad it
returns the previous state (the last good one, since every returned state is good) with zero velocity,
the previous pose, zero impulses and ``flag = True`` (the external wrench is the attempted step's: it was
applied). Other characters of a vmapped batch are untouched
because the choice is a per-character ``jnp.where``. The pre-step state is the last good one as long as
every state fed in came out of ``guarded_step`` (a state that was already bad on the way in is reset to
itself with zero velocity, which repairs a NaN/exploded velocity but not a NaN position).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from pomp_jax.sim.pose import Pose, qpos_to_pose
from pomp_jax.sim.step import Sim, SimState, sim_step


@dataclass(frozen=True)
class FaultConfig:
    max_qvel: float = 200.0     # rad/s or m/s; larger is an explosion
    max_height: float = 100.0   # |root position| in metres


def is_bad(state: SimState, config: FaultConfig = FaultConfig()) -> jax.Array:
    """() bool: non-finite qpos/qvel, a dof velocity above ``max_qvel`` or a root far out of the scene."""
    d = state.data
    finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
    fast = jnp.max(jnp.abs(jnp.nan_to_num(d.qvel, nan=0.0))) > config.max_qvel
    far = jnp.max(jnp.abs(jnp.nan_to_num(d.qpos[:3], nan=0.0))) > config.max_height
    return ~finite | fast | far


def reset_state(good: SimState) -> SimState:
    """The last good state with zero velocity."""
    return good._replace(data=good.data.replace(qvel=jnp.zeros_like(good.data.qvel),
                                                qacc_warmstart=jnp.zeros_like(good.data.qacc_warmstart)))


def guarded_step(sim: Sim, state: SimState, target: Pose, pushes=None, pull=None,
                 config: FaultConfig = FaultConfig(), **conditioning):
    """``sim_step`` that never returns a bad state. Returns (state, pose, impulses, flag, wrench). ``conditioning``:
    ``sim_step``'s keyword options (terrain, lift_targets, track_velocity, interpolate_targets,
    root_scale). A reset state keeps the new
    frame count and the new ``prev_target`` (as ``CSim.guarded_step``: the target was stepped toward)."""
    new, pose, imp, wrench = sim_step(sim, state, target, pushes, pull, **conditioning)
    bad = is_bad(new, config) | is_bad(state, config)
    fallback = reset_state(state)
    fallback = fallback._replace(frame=new.frame, prev_target=new.prev_target)
    keep = lambda a, b: jnp.where(bad, a, b)  # noqa: E731
    out_state = jax.tree_util.tree_map(keep, fallback, new)
    old_pose = qpos_to_pose(sim.meta.pose_map, state.data.qpos)
    out_pose = jax.tree_util.tree_map(keep, old_pose, pose)
    return out_state, out_pose, jnp.where(bad, 0.0, imp), bad, wrench

"""Forward kinematics (NumPy or JAX) and the tree walks of any :class:`~pomp_jax.motion.types.Skeleton`.

Conventions (see ``docs/motion.md``): quaternions are (w, x, y, z); a joint's local rotation maps child-frame
vectors into the parent frame; a joint's local translation is its origin expressed in the parent frame.
So, for joint j with parent p::

    global_rot[j] = global_rot[p] * local_rot[j]
    global_pos[j] = global_pos[p] + rotate(global_rot[p], local_trans[j])

and the root's local rotation/translation are its world rotation/position.

The FK is a Python loop over tree depth levels (the topology is static): all joints of one depth are composed
in one vectorised step from their parents in the previous level; it works for any number of leading (frame,
clip, ...) dimensions. Like ``motion/rotations.py`` it computes in float64 NumPy for NumPy inputs (host-side
data preparation) and in ``jax.numpy`` for JAX arrays (under ``jit``/``vmap``/``grad``).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ShapeError
from .rotations import array_namespace
from .rotations import quat_mul as _qmul
from .rotations import quat_rotate as _qrot
from .types import Clip, Skeleton

__all__ = ["ancestors", "forward_kinematics", "fk_positions_scan", "end_site_positions", "fk_clip", "fk_clip_full",
           "validate_skeleton"]


def validate_skeleton(skeleton: Skeleton) -> None:
    """Raise ShapeError unless parents are topologically ordered (parents[j] < j, one or more roots)."""
    for j, p in enumerate(skeleton.parents):
        if not (-1 <= p < j):
            raise ShapeError(
                f"joint {j} ({skeleton.names[j]!r}) has parent {p}; expected -1 <= parent < {j}",
                field="skeleton.parents",
            )


def _check_inputs(skeleton: Skeleton, rotations, translations) -> None:
    j = skeleton.num_joints
    rs, ts = tuple(np.shape(rotations)), tuple(np.shape(translations))
    if len(rs) < 2 or rs[-2:] != (j, 4):
        raise ShapeError(f"shape {rs}, expected (..., {j}, 4)", field="rotations")
    if len(ts) < 2 or ts[-2:] != (j, 3):
        raise ShapeError(f"shape {ts}, expected (..., {j}, 3)", field="translations")
    if rs[:-2] != ts[:-2]:
        raise ShapeError(f"leading dims {rs[:-2]} of rotations differ from {ts[:-2]} of translations",
                         field="translations")


def ancestors(parents: Sequence[int], j: int) -> list[int]:
    """Joint j's strict ancestors, nearest first (parent, grandparent, ..., root)."""
    out: list[int] = []
    p = int(parents[j])
    while p >= 0:
        out.append(p)
        p = int(parents[p])
    return out


@lru_cache(maxsize=256)
def _levels(parents: tuple[int, ...]) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Per depth level: (joint indices at that level, index of each one's parent in the previous level)."""
    depth: list[int] = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    by_depth: dict[int, list[int]] = {}
    for j, d in enumerate(depth):
        by_depth.setdefault(d, []).append(j)
    out = []
    slot: dict[int, int] = {}
    for d in range(len(by_depth)):
        js = by_depth[d]
        pidx = [slot[parents[j]] for j in js] if d > 0 else []
        out.append((np.array(js, dtype=np.int32), np.array(pidx, dtype=np.int32)))
        slot = {j: i for i, j in enumerate(js)}
    return tuple(out)


def forward_kinematics(skeleton: Skeleton, rotations, translations):
    """Global joint rotations and positions (the one FK of the project).

    skeleton:     J joints, ``parents[j] < j``.
    rotations:    (..., J, 4) local unit quaternions (w, x, y, z).
    translations: (..., J, 3) local translations (root: world position), any length unit.
    Returns ``(global_rotations (..., J, 4), global_positions (..., J, 3))`` in the same unit: float64 NumPy
    when both inputs are NumPy, ``jax.numpy`` when either is a JAX array or tracer (jittable, differentiable;
    the skeleton is a pytree whose topology is static). Any leading dims.

    All joints of one tree depth are composed at once. Under JAX an optimization barrier between depths
    stops XLA from fusing (and so re-computing) the whole chain into every joint, which keeps compile time
    linear in the depth.
    """
    _check_inputs(skeleton, rotations, translations)
    validate_skeleton(skeleton)
    xp = array_namespace(rotations, translations)
    if xp is np:
        rotations = np.asarray(rotations, np.float64)
        translations = np.asarray(translations, np.float64)
    else:
        rotations = jnp.asarray(rotations)
        translations = jnp.asarray(translations)
    levels = _levels(tuple(skeleton.parents))
    grot: list = []
    gpos: list = []
    order: list[np.ndarray] = []
    for d, (js, pidx) in enumerate(levels):
        q, t = rotations[..., js, :], translations[..., js, :]
        if d == 0:
            r, p = q, t
        else:
            pr, pp = grot[-1][..., pidx, :], gpos[-1][..., pidx, :]
            r, p = _qmul(pr, q), pp + _qrot(pr, t)
        if xp is not np and d + 1 < len(levels):
            r, p = jax.lax.optimization_barrier((r, p))
        grot.append(r)
        gpos.append(p)
        order.append(js)
    inv = np.argsort(np.concatenate(order))
    return xp.concatenate(grot, axis=-2)[..., inv, :], xp.concatenate(gpos, axis=-2)[..., inv, :]


def fk_positions_scan(parents: tuple[int, ...], local, translations) -> jax.Array:
    """(J, 3) global positions of one pose from local rotation MATRICES (J, 3, 3) and translations (J, 3), JAX.

    The same composition as :func:`forward_kinematics`, written as a ``lax.scan`` over the joints in order so
    that a solver's graph (the IK of ``motion.onto``) holds one joint's composition, not the whole tree:
    inside a Levenberg-Marquardt loop it compiles about three times faster than the level-wise FK.
    """
    j_n = len(parents)
    local, translations = jnp.asarray(local), jnp.asarray(translations)
    par = jnp.asarray(np.maximum(np.asarray(parents), 0))
    has = jnp.asarray(np.asarray(parents) >= 0)
    dt = local.dtype

    def body(carry, j):
        gr, gp = carry
        pr = jnp.where(has[j], gr[par[j]], jnp.eye(3, dtype=dt))
        pp = jnp.where(has[j], gp[par[j]], jnp.zeros(3, dt))
        return (gr.at[j].set(pr @ local[j]), gp.at[j].set(pp + pr @ translations[j])), None

    (_, gp), _ = jax.lax.scan(body, (jnp.zeros((j_n, 3, 3), dt), jnp.zeros((j_n, 3), dt)), jnp.arange(j_n))
    return gp


def end_site_positions(skeleton: Skeleton, global_rotations, global_positions):
    """(..., E, 3) positions of the skeleton's BVH End Sites (toe tips, head top, finger tips).

    global_rotations (..., J, 4) and global_positions (..., J, 3) come from :func:`forward_kinematics`;
    End Site e sits at ``pos[parent] + rotate(rot[parent], offset)``. E = len(skeleton.end_sites) (may be 0).
    NumPy in -> NumPy out, JAX in -> JAX out.
    """
    xp = array_namespace(global_rotations, global_positions)
    gr, gp = xp.asarray(global_rotations), xp.asarray(global_positions)
    _check_inputs(skeleton, gr, gp)
    if not skeleton.end_sites:
        return xp.zeros(gp.shape[:-2] + (0, 3), gp.dtype)
    idx = np.array([p for p, _ in skeleton.end_sites], dtype=np.int32)
    off = xp.asarray(np.array([o for _, o in skeleton.end_sites], dtype=np.float64), dtype=gp.dtype)
    return gp[..., idx, :] + _qrot(gr[..., idx, :], off)


def fk_clip_full(clip: Clip) -> tuple[np.ndarray, np.ndarray]:
    """(global rotations (F, J, 4), global positions (F, J, 3)) of a clip, float64 NumPy, clip units."""
    return forward_kinematics(clip.skeleton, np.asarray(clip.rotations, np.float64),
                              np.asarray(clip.translations, np.float64))


def fk_clip(clip: Clip) -> np.ndarray:
    """(F, J, 3) global joint positions of a clip, float64 NumPy, in the clip's length unit."""
    return fk_clip_full(clip)[1]

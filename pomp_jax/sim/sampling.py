"""The predictive-sampling planner's arithmetic (``sim.mpc``'s module doc, steps 2-5), one implementation for both
rollout engines.

Every function takes the array module ``xp`` first: ``numpy`` for the C MuJoCo rollouts (``mpc.SamplingMPC``,
float64, no JAX dispatch inside the per-frame loop) or ``jax.numpy`` for the MJX rollouts (``mpc_mjx``, jitted and
vmapped over characters). The rollout engines only step the plant and report ``Rollouts``; candidates, the
spline, the cost and the selection are these functions. Positions are in MuJoCo's world frame (z up), metres;
velocities m/s; offsets rad.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Rollouts(NamedTuple):
    """What each candidate's rollout did at the end of each horizon frame (MuJoCo world frame).
    body (N, H, B, 3) the tracked bodies' positions (m); root_pos (N, H, 3) ``qpos[0:3]``; root_vel (N, H, 3)
    ``qvel[0:3]`` (m/s); up (N, H, U, 3) the world z axis of the upright bodies (pelvis, chest); com (N, H, 3) the
    centre of mass (``subtree_com[1]``)."""

    body: object
    root_pos: object
    root_vel: object
    up: object
    com: object


class HorizonRef(NamedTuple):
    """The reference over the horizon, the same fields for one frame each (H, ...): body (H, B, 3), root_pos
    (H, 3) the target's ``qpos[0:3]``, root_vel (H, 3) the last substep's set-point velocity ``vref[:, -1, 0:3]``,
    up (H, U, 3), com (H, 3); valid (H,) bool: frames that exist (a horizon padded past the clip's end has
    False there, and those frames cost nothing)."""

    body: object
    root_pos: object
    root_vel: object
    up: object
    com: object
    valid: object


class Scored(NamedTuple):
    """cost (N,); failed (N,) bool: a tracked body beyond the failure distance at some valid frame; first_fail
    (N,) int: the first such horizon frame (-1: none); fail_body (N,) int: the index (into the tracked bodies) of
    the farthest failing body at that frame (-1: none)."""

    cost: object
    failed: object
    first_fail: object
    fail_body: object


def shift_knots(xp, best, horizon_substeps: int, shift_substeps: int):
    """(knots, D): the spline ``best`` (knots, D) advanced by ``shift_substeps`` substeps, its last knot held (knots
    evenly over substeps 0 .. horizon_substeps - 1; ``np.interp``'s rule)."""
    nk = best.shape[0]
    if nk == 1:
        return best
    span = max(horizon_substeps - 1, 1)
    x = np.minimum(np.linspace(0, horizon_substeps - 1, nk) + shift_substeps, horizon_substeps - 1)
    pos = x * (nk - 1) / span
    k0 = np.minimum(np.floor(pos).astype(int), nk - 2)
    w = (pos - k0)[:, None]
    return (1 - w) * best[k0] + w * best[k0 + 1]


def candidates(xp, shifted, noise, sigma: float, limit: float):
    """(N, knots, D) candidate knots: row 0 the shifted nominal ``shifted`` (knots, D), row 1 zero (the plain
    PD), rows 2.. the nominal plus ``sigma`` x ``noise`` (N - 2, knots, D) standard normal; all clipped to
    |u| <= ``limit``."""
    rows = xp.concatenate([shifted[None], xp.zeros_like(shifted)[None], shifted[None] + sigma * noise], axis=0)
    return xp.clip(rows, -limit, limit)


def spline(xp, knots, length: int):
    """(N, length, D) offsets per substep of the linear spline through ``knots`` (N, nk, D), the knots evenly
    over substeps 0 .. length - 1."""
    nk = knots.shape[1]
    if nk == 1:
        return xp.repeat(knots, length, axis=1)
    x = np.arange(length) * (nk - 1) / max(length - 1, 1)
    k0 = np.minimum(x.astype(int), nk - 2)
    w = (x - k0)[None, :, None]
    return (1 - w) * knots[:, k0] + w * knots[:, k0 + 1]


def score(xp, roll: Rollouts, ref: HorizonRef, knots, cfg, fail_distance: float, fail_mask, relative: bool
          ) -> Scored:
    """J_n of ``sim.mpc``'s module doc (step 4) for the candidates ``knots`` (N, nk, D) and their ``roll``
    against ``ref``; ``cfg`` an ``MPCConfig`` (its weights); ``fail_mask`` (B,) bool the bodies the failure rule
    reads; ``relative``: bodies about their root's horizontal position (rollout ``root_pos[..., 0:2]``,
    reference ``ref.root_pos[:, 0:2]``). A non-finite rollout fails and costs 1e9 per frame."""
    body, rbody = roll.body, ref.body[None]
    if relative:                                     # about the root's horizontal position (MuJoCo x, y)
        horizontal = np.array([1.0, 1.0, 0.0])
        body = body - (roll.root_pos * horizontal)[..., None, :]
        rbody = rbody - (ref.root_pos * horizontal)[None, :, None, :]
    dist = xp.sqrt(xp.sum((body - rbody) ** 2, axis=-1))                                 # (N, H, B)
    finite = xp.isfinite(dist)
    mask = xp.asarray(fail_mask, bool)
    bad = ~xp.all(xp.where(mask, dist <= fail_distance, True), axis=-1) | ~xp.all(finite, axis=-1)
    bad = bad & xp.asarray(ref.valid, bool)[None]                                         # (N, H)
    failed_by = xp.cumsum(bad.astype(np.int32), axis=1) > 0
    any_bad = xp.any(bad, axis=1)
    first = xp.where(any_bad, xp.argmax(bad, axis=1), -1)
    worst = xp.where(mask, xp.where(finite, dist, np.inf), -np.inf)
    body_at = xp.take_along_axis(xp.argmax(worst, axis=-1), xp.maximum(first, 0)[:, None], axis=1)[:, 0]
    fail_body = xp.where(any_bad, body_at, -1)
    d = xp.where(finite, dist, 10.0)
    c = (cfg.w_body * xp.mean(d ** 2, axis=-1)
         + cfg.w_root * xp.sum((roll.root_pos - ref.root_pos[None]) ** 2, axis=-1)
         + cfg.w_vel * xp.sum((roll.root_vel - ref.root_vel[None]) ** 2, axis=-1)
         + cfg.w_up * xp.sum((roll.up - ref.up[None]) ** 2, axis=(-2, -1))
         + cfg.w_com * xp.sum((roll.com[..., 0:2] - ref.com[None, :, 0:2]) ** 2, axis=-1)
         + cfg.w_fail * failed_by)
    c = xp.where(xp.isfinite(c), c, 1e9)
    c = xp.where(xp.asarray(ref.valid, bool)[None], c, 0.0)
    horizon = xp.sum(xp.asarray(ref.valid, np.int32))
    cost = cfg.w_effort * xp.mean(knots ** 2, axis=(1, 2)) * horizon + xp.sum(c, axis=1)
    return Scored(cost, any_bad, first, fail_body)


def select(xp, cost, knots, temperature: float):
    """(the next nominal (nk, D), the best candidate's index): the cheapest candidate, or with ``temperature`` > 0
    the MPPI mean with weights exp(-(J - J_min) / (T mean(J - J_min)))."""
    k = xp.argmin(cost)
    if temperature > 0:
        gap = cost - xp.min(cost)
        w = xp.exp(-gap / (temperature * xp.maximum(xp.mean(gap), 1e-12)))
        return xp.tensordot(w / xp.sum(w), knots, axes=1), k
    return knots[k], k


__all__ = ["HorizonRef", "Rollouts", "Scored", "candidates", "score", "select", "shift_knots", "spline"]

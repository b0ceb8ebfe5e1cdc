"""The sampling MPC with MJX rollouts: jitted, its candidates and a batch of characters vmapped (issue 19 item 2).

The planner of ``sim.mpc`` (its module doc, steps 0-5), with the same plant, set points and arithmetic:
``mpc.spring_model`` (the PD's kp as joint stiffness toward ``qpos_spring``, kd as implicit ``dof_damping``),
``mpc.references`` and ``mpc.reference_arrays`` (host NumPy, once per character), ``sim.sampling`` for the
candidates, spline, cost and selection (with ``jax.numpy``). What differs is the engine: each candidate's rollout
is a ``lax.scan`` of ``mjx.step`` over the horizon's H x K substeps, the N candidates are ``vmap``-ed, the
character's frames are a ``lax.scan`` over the clip (plan, step K substeps, the failure reset of
``mpc.track_mpc``), and B characters are ``vmap``-ed over all of it, so a batch of characters is solved together
on one device. The noise comes from ``jax.random`` (one seed per character), so a plan matches the C path's
arithmetic, not its draws. The root's 6 dofs get exactly 0 (no external wrench; there is no assist option here).
Everything returned passes through ``jax.lax.stop_gradient``. Float32 (MJX's default).

Cost: B x N x H x K ``mjx.step`` per frame (32 x 24 x 4 = 3,072 per character with the defaults): a GPU's work.
On this project's 2-core CPU MJX runs about 2,300-3,600 character-steps/s on a plane, so C MuJoCo
(``mpc.track_mpc``) stays the replay's engine there (``experiments/bench_mpc.py`` prints both).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pomp_jax.errors import PompInputError
from pomp_jax.sim.character import C2M
from pomp_jax.sim.contacts import geom_contact_forces
from pomp_jax.sim.mpc import (
    MPCConfig,
    hold_finite,
    offset_dofs,
    reference_arrays,
    references,
    spring_model,
    upright_bodies,
)
from pomp_jax.sim.sampling import HorizonRef, Rollouts, candidates, score, select, shift_knots, spline
from pomp_jax.sim.wrench import RootWrench, Wrench


@dataclass(frozen=True, eq=False)
class MJXPlanner:
    """The static part of the MJX MPC for one skeleton (equal, and hashed, by value: a jit static argument, so the
    clips of one skeleton share a compilation; what differs per clip, the gains and the weight, is in
    ``Reference``): the config, K substeps per frame, the offset dofs (D,), the tracked bodies (B,), the upright
    bodies (U,), the collider geoms (C,), the failure distance (m) and mask (B,) bool, relative scoring
    (``SamplingMPC``'s), and the external-wrench measure's sources (``RootWrench`` with weight 1: newtons)."""

    config: MPCConfig
    substeps: int
    dofs: np.ndarray
    body_ids: np.ndarray
    up_bodies: np.ndarray
    geoms: np.ndarray
    fail_distance: float
    fail_mask: np.ndarray
    relative: bool
    measure: RootWrench

    def _key(self) -> tuple:
        arrays = (self.dofs, self.body_ids, self.up_bodies, self.geoms, self.fail_mask)
        return (self.config, self.substeps, self.fail_distance, self.relative, self.measure,
                *((a.dtype.str, a.shape, a.tobytes()) for a in arrays))

    def __eq__(self, other) -> bool:
        return isinstance(other, MJXPlanner) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


class Reference(NamedTuple):
    """One character's clip reference, host-built (``reference``), per frame: sp (F, K, nq) set points, ff (F, K,
    nv) the kd v* torque, tq (F, nq) targets, vc (F, nv) their central velocities (the reset state), target
    (``HorizonRef`` with F frames, every frame valid) the cost's reference, held (F,) bool the non-finite target
    frames ``hold_finite`` replaced, kpd (D,) the PD's kp on the offset dofs, weight () m g (N)."""

    sp: jax.Array
    ff: jax.Array
    tq: jax.Array
    vc: jax.Array
    target: HorizonRef
    held: jax.Array
    kpd: jax.Array
    weight: jax.Array


class Tracked(NamedTuple):
    """``track``'s result for B characters: qpos (B, F, nq), impulses (B, F, C, 3) canonical world N s per frame,
    failed (B, F) bool (a reset, or a held non-finite target), wrench (``Wrench``, (B, F - 1, K) fields), seconds
    (wall time of the jitted call, compilation included on the first)."""

    qpos: np.ndarray
    impulses: np.ndarray
    failed: np.ndarray
    wrench: Wrench
    seconds: float


def make_planner(model: mujoco.MjModel, body_ids, collider_geoms, substeps: int, fail_distance: float,
                 config: MPCConfig = MPCConfig(), relative: bool = False,
                 fail_mask: np.ndarray | None = None) -> MJXPlanner:
    """The ``MJXPlanner`` of a clip ``model`` of the skeleton."""
    dofs = offset_dofs(model, config.dofs)
    ids = np.asarray(body_ids)
    mask = np.ones(len(ids), bool) if fail_mask is None else np.asarray(fail_mask, bool)
    measure = replace(RootWrench.of(model), weight=1.0)
    return MJXPlanner(config, int(substeps), dofs, ids, upright_bodies(model), np.asarray(collider_geoms),
                      float(fail_distance), mask, bool(relative), measure)


def reference(model: mujoco.MjModel, planner: MJXPlanner, kp: np.ndarray, target_qpos: np.ndarray,
              ref_world: np.ndarray, fps: float, frames: int | None = None) -> Reference:
    """``Reference`` of one clip: ``target_qpos`` (F, nq) on the spring ``model`` (``mpc.spring_model`` with the PD's
    gains ``kp`` (nv,)), ``ref_world`` (F, B, 3) the tracked bodies' mocap positions (canonical world, ``C2M`` from
    MuJoCo's). ``frames`` >= F: pad to that many frames (the last one repeated, not valid in any horizon), so that
    clips of different lengths share a compilation."""
    tq, held = hold_finite(target_qpos)
    F = len(tq)
    if np.shape(ref_world) != (F, len(planner.body_ids), 3):
        raise PompInputError(f"ref_world has shape {np.shape(ref_world)}, expected {(F, len(planner.body_ids), 3)}",
                             field="ref_world")
    pad = max(0, (F if frames is None else int(frames)) - F)
    tq = np.concatenate([tq, np.repeat(tq[-1:], pad, 0)])
    held = np.concatenate([held, np.zeros(pad, bool)])
    ref_world = np.concatenate([ref_world, np.repeat(np.asarray(ref_world)[-1:], pad, 0)])
    sp, vref, vc = references(model, tq, fps, planner.substeps)
    ff, com, up = reference_arrays(model, vref, tq, planner.up_bodies)
    target = HorizonRef(np.asarray(ref_world) @ C2M.T, tq[:, 0:3], vref[:, -1, 0:3], up, com,
                        np.arange(F + pad) < F)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return Reference(f32(sp), f32(ff), f32(tq), f32(vc), HorizonRef(*map(f32, target[:-1]), jnp.asarray(target[-1])),
                     jnp.asarray(held), f32(np.asarray(kp, np.float64)[planner.dofs]),
                     f32(RootWrench.of(model).weight))


def _substep(p: MJXPlanner, model: mjx.Model, d: mjx.Data, kpd: jax.Array, sp: jax.Array, ff: jax.Array,
             u: jax.Array) -> mjx.Data:
    """One physics step of the plant: set point ``sp`` (nq,), kd v* ``ff`` (nv,), offset ``u`` (D,) rad with kp
    ``kpd`` (D,)."""
    qfrc = ff.at[p.dofs].add(kpd * u)
    return mjx.step(model.replace(qpos_spring=sp), d.replace(qfrc_applied=qfrc))


def _summary(p: MJXPlanner, d: mjx.Data):
    return (d.xpos[p.body_ids], d.qpos[0:3], d.qvel[0:3], d.xmat[p.up_bodies][:, :, 2], d.subtree_com[1])


def rollout(p: MJXPlanner, model: mjx.Model, d: mjx.Data, kpd: jax.Array, U: jax.Array, sp: jax.Array,
            ff: jax.Array):
    """(the state at the horizon's end, ``Rollouts`` fields for one candidate (H, ...)): offsets ``U`` (H K, D)
    per substep (kp ``kpd`` (D,)) from state ``d``, set points ``sp`` (H, K, nq), ``ff`` (H, K, nv)."""
    H, K = sp.shape[0], sp.shape[1]

    def frame(d, xs):
        def sub(d, ys):
            return _substep(p, model, d, kpd, *ys), None
        d, _ = jax.lax.scan(sub, d, xs)
        return d, _summary(p, d)

    return jax.lax.scan(frame, d, (sp, ff, U.reshape(H, K, -1)))


def horizon(ref: Reference, i: jax.Array, H: int):
    """(``HorizonRef`` of frames i .. i + H - 1, sp (H, K, nq), ff (H, K, nv)): indices past the clip's end hold its
    last frame and are not valid (they cost nothing), nor are the frames ``reference`` padded."""
    F = ref.tq.shape[0]
    idx = i + jnp.arange(H)
    at = jnp.minimum(idx, F - 1)
    t = jax.tree_util.tree_map(lambda a: a[at], ref.target)
    return t._replace(valid=(idx < F) & t.valid), ref.sp[at], ref.ff[at]


def plan(p: MJXPlanner, model: mjx.Model, d: mjx.Data, nominal: jax.Array, key: jax.Array, ref: Reference,
         i: jax.Array):
    """One update (``SamplingMPC.plan``): (offsets (every, K, D) for frames i .., the next nominal (knots, D),
    ``sampling.Scored``, the best candidate's index) from the character's state ``d`` before frame i."""
    c, K = p.config, p.substeps
    L = c.horizon * K
    shifted = shift_knots(jnp, nominal, L, c.every * K)
    noise = jax.random.normal(key, (c.samples - 2,) + shifted.shape, shifted.dtype)
    cand = candidates(jnp, shifted, noise, c.sigma, c.limit)
    U = spline(jnp, cand, L)
    target, sp, ff = horizon(ref, i, c.horizon)
    _, summary = jax.vmap(rollout, in_axes=(None, None, None, None, 0, None, None))(p, model, d, ref.kpd, U, sp, ff)
    sc = score(jnp, Rollouts(*summary), target, cand, c, p.fail_distance, p.fail_mask, p.relative)
    best, k = select(jnp, sc.cost, cand, c.temperature)
    u = spline(jnp, best[None], L)[0, :c.every * K].reshape(c.every, K, -1)
    return u, best, sc, k


def _reset(model: mjx.Model, ref: Reference, i: jax.Array) -> mjx.Data:
    d = mjx.make_data(model)
    return mjx.forward(model, d.replace(qpos=ref.tq[i], qvel=ref.vc[i]))


def track_one(p: MJXPlanner, model: mjx.Model, ref: Reference, key: jax.Array):
    """One character's clip (``mpc.track_mpc``'s loop): frame 0 at its target and central velocity; every frame a
    plan when due, K substeps of its first frame, a failure (a tracked body beyond the failure distance, or a
    non-finite state) reset to that frame's target with the nominal forgotten. A scanned, vmapped frame cannot skip
    work, so with ``every`` > 1 the plan (and the reset state) are computed every frame and kept only when due or
    needed: ``every`` saves nothing here. Returns (qpos (F, nq), impulses (F, C, 3), failed (F,), force (F - 1, K),
    torque (F - 1, K))."""
    c, K = p.config, p.substeps
    F = ref.tq.shape[0]
    dt = model.opt.timestep
    D = len(p.dofs)
    geoms = p.geoms

    def frame(carry, i):
        d, nominal, u_plan, at, key = carry
        key, sub = jax.random.split(key)
        due = at >= c.every
        u_new, nominal_new, _, _ = plan(p, model, d, nominal, sub, ref, i)
        u_plan = jnp.where(due, u_new, u_plan)
        nominal = jnp.where(due, nominal_new, nominal)
        at = jnp.where(due, 0, at)
        u = u_plan[jnp.minimum(at, c.every - 1)]

        def sub_step(d, ys):
            d = _substep(p, model, d, ref.kpd, *ys)
            force, torque = p.measure.ratios(d)                 # newtons, N m (the measure's weight is 1)
            return d, (geom_contact_forces(model, d)[geoms], force / ref.weight, torque / ref.weight)

        d, (forces, w_force, w_torque) = jax.lax.scan(sub_step, d, (ref.sp[i], ref.ff[i], u))
        at = at + 1
        imp = forces.sum(0) * dt @ jnp.asarray(C2M, forces.dtype)
        ok = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        dist = jnp.linalg.norm(d.xpos[p.body_ids] - ref.target.body[i], axis=-1)
        bad = ~(ok & jnp.all(dist <= p.fail_distance))
        d = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), _reset(model, ref, i), d)
        nominal = jnp.where(bad, 0.0, nominal)
        at = jnp.where(bad, c.every, at)
        imp = jnp.where(bad, 0.0, imp)
        return (d, nominal, u_plan, at, key), (d.qpos, imp, bad, w_force, w_torque)

    d0 = _reset(model, ref, jnp.asarray(0))
    carry = (d0, jnp.zeros((c.knots, D), jnp.float32), jnp.zeros((c.every, K, D), jnp.float32),
             jnp.asarray(c.every), key)
    _, (qpos, imp, failed, force, torque) = jax.lax.scan(frame, carry, jnp.arange(1, F))
    qpos = jnp.concatenate([d0.qpos[None], qpos])
    imp = jnp.concatenate([imp[:1], imp])                 # frame 0 is not stepped: it repeats frame 1's
    failed = jnp.concatenate([jnp.zeros(1, bool), failed]) | ref.held
    return jax.tree_util.tree_map(jax.lax.stop_gradient, (qpos, imp, failed, force, torque))


def track(model, kp: np.ndarray, target_qpos: np.ndarray, ref_world: np.ndarray, body_ids, collider_geoms,
          fps: float, substeps: int, fail_distance: float, config: MPCConfig = MPCConfig(), seeds=None,
          bucket: int = 1) -> Tracked:
    """``mpc.track_mpc`` for B characters at once on MJX. ``model``: the clip model with the PD's kd as
    ``dof_damping``, shared by the characters, or a sequence of B such models of one skeleton (each clip its own
    bone lengths and refitted feet); ``kp`` (nv,) or (B, nv) the PD's gains; ``target_qpos`` (B, F, nq);
    ``ref_world`` (B, F, b, 3) canonical mocap positions of ``body_ids`` (b,); ``collider_geoms`` (C,); ``seeds``
    (B,) ints (default ``config.seed`` + the character's index); ``bucket``: run the clip padded to a multiple of
    that many frames (``reference``; one compilation per padded length), the outputs cut back to F. A character's
    failure or non-finite target is its own: the others are not touched."""
    target_qpos = np.asarray(target_qpos, np.float64)
    per_character = not isinstance(model, mujoco.MjModel)
    models = list(model) if per_character else [model]
    nq = models[0].nq
    if target_qpos.ndim != 3 or target_qpos.shape[-1] != nq:
        raise PompInputError(f"target_qpos has shape {target_qpos.shape}, expected (B, F, {nq})", field="target_qpos")
    B = target_qpos.shape[0]
    if per_character and len(models) != B:
        raise PompInputError(f"{len(models)} models for {B} characters", field="model")
    kps = np.broadcast_to(np.asarray(kp, np.float64), (B, models[0].nv))
    seeds = [config.seed + b for b in range(B)] if seeds is None else list(seeds)
    if len(seeds) != B:
        raise PompInputError(f"{len(seeds)} seeds for {B} characters", field="seeds")
    springs = [spring_model(models[b if per_character else 0], kps[b]) for b in range(B if per_character else 1)]
    planners = [make_planner(m, body_ids, collider_geoms, substeps, fail_distance, config) for m in springs]
    p = planners[0]
    if any(q != p for q in planners[1:]):
        raise PompInputError("the characters' models differ in structure (dofs, bodies, colliders or force sources);"
                             " batch only clips of one skeleton", field="model")
    F = target_qpos.shape[1]
    padded = -(-F // max(int(bucket), 1)) * max(int(bucket), 1)
    refs = [reference(springs[b if per_character else 0], p, kps[b], target_qpos[b], ref_world[b], fps, padded)
            for b in range(B)]
    stack = lambda trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)
    mj = stack([mjx.put_model(m) for m in springs]) if per_character else mjx.put_model(springs[0])
    keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
    t0 = time.perf_counter()
    out = _track_batch(p, per_character, mj, stack(refs), keys)
    qpos, imp, failed, force, torque = jax.tree_util.tree_map(lambda a: np.asarray(a)[:, :F],
                                                              jax.block_until_ready(out))
    force, torque = force[:, :F - 1], torque[:, :F - 1]
    return Tracked(qpos, imp, failed, Wrench(force, torque, np.zeros_like(force, bool)), time.perf_counter() - t0)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _track_batch(p: MJXPlanner, per_character: bool, model: mjx.Model, refs: Reference, keys: jax.Array):
    """``track_one`` vmapped over the characters (their references and keys, and their models when
    ``per_character``)."""
    return jax.vmap(track_one, in_axes=(None, 0 if per_character else None, 0, 0))(p, model, refs, keys)


__all__ = [
    "MJXPlanner",
    "Reference",
    "Tracked",
    "horizon",
    "make_planner",
    "plan",
    "reference",
    "rollout",
    "track",
    "track_one",
]

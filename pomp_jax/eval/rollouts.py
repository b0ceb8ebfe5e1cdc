"""Rollouts of the evaluated generators: the closed loop (``pomp_jax.loop``: MJX scan, or C MuJoCo between
its jitted stages, ``pomp_jax.realtime``) and PFNN's kinematic autoregressive rollout of the same loop
structure (the baseline has no dynamic module), vmapped over characters and timed.

PFNN's scalar phase in the rollout: with a ``pae`` checkpoint the angle of the dominant channel (largest
running mean amplitude) of p_{i-1}, the phase the model itself predicted one frame earlier; with a
``contacts`` checkpoint a causal version of ``kinematic.data.pfnn_phase_from_contacts``: at a touch-down
of the left (right) foot of the generated pose the phase jumps to the next 0 (pi) and its rate becomes the
last event interval's, in between it advances at that rate (first rate: one cycle per second).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import loop as L
from pomp_jax.eval.clips import ClipBatch
from pomp_jax.eval.config import MODELS_WITH_LOOP, EvalConfig
from pomp_jax.eval.generators import Generator, PFNNSpec
from pomp_jax.eval.metrics import runtime_per_frame
from pomp_jax.kinematic.pfnn import pfnn_apply
from pomp_jax.motion.features import FeatureConfig
from pomp_jax.motion.layout import split
from pomp_jax.motion.rotations import TWO_PI
from pomp_jax.realtime import HostLoop
from pomp_jax.realtime_mpc import mpc_loop
from pomp_jax.sim.wrench import Wrench

Array = jax.Array


class PFNNPhase(NamedTuple):
    """Scalar phase state of the PFNN rollout: phi () rad of frame i-1, rate () rad/frame, last () frame of
    the last touch-down (-1: none yet), last_phase () unwrapped phase there, prev (2,) left/right contact
    of frame i-1, amp (C,) running sum of the centre-sample amplitudes of p (dominant channel)."""

    phi: Array
    rate: Array
    last: Array
    last_phase: Array
    prev: Array
    amp: Array


class Rollout(NamedTuple):
    """Per frame (leading B, F): positions (J, 3) the fed-back (simulated, or kinematic) world joint
    positions (m); target (J, 3) the kinematic target's; root_pos (2,), root_yaw () the root frame;
    failed () bool simulator reset; pose_root (3,) / pose_rotations (J, 4) the fed-back Pose (canonical
    world root position, local rotations) the positions come from; wrench: the external wrench on the root per
    physics step (``sim.wrench.Wrench``, (K,) fields per frame; None without a simulator)."""

    positions: Array
    target: Array
    root_pos: Array
    root_yaw: Array
    failed: Array
    pose_root: Array
    pose_rotations: Array
    wrench: Wrench | None = None


def _centre_amplitudes(layout, phase: Array) -> tuple[Array, Array]:
    s, c = layout.trajectory_samples, layout.phase_channels
    pe = phase.reshape(s, c, 2)[s // 2]
    return pe, jnp.sqrt(jnp.sum(pe * pe, axis=-1) + 1e-20)


def pfnn_step(spec: PFNNSpec, models, carry, controls_t):
    """One frame of PFNN (kinematic only), the structure of ``loop.pomp_step`` without the simulator and
    the PAE: x_i from the state (``loop.assemble_x``) conditioned as the loop's (``loop.condition_inputs``),
    y_i = PFNN(x_i, phase_{i-1}), target pose, the
    loop's next state (``loop.root_frame_motion``, ``loop.next_state``); then the scalar phase of frame i
    (module doc). carry: (LoopState, PFNNPhase)."""
    state, ph = carry
    cfg = models.config
    lay = cfg.layout
    key, _ = jax.random.split(state.key)
    x = L.assemble_x(models, state, controls_t)
    xn = L.condition_inputs(cfg, models.norm, x)              # the loop's conditioning (statistics, mask, clip)
    if spec.mode == "pae":
        pe, amp = _centre_amplitudes(lay, state.phase)
        amp_sum = ph.amp + amp
        k = jnp.argmax(amp_sum)
        scalar = jnp.mod(jnp.arctan2(pe[k, 1], pe[k, 0]), TWO_PI)
    else:
        amp_sum, scalar = ph.amp, ph.phi
    yn = pfnn_apply(models.kinematic, cfg.kinematic, xn[None], scalar[None])[0]
    yp = split(yn * models.norm["y_std"] + models.norm["y_mean"], lay.y_slices)
    kin_pos, kin_yaw = L.advance_root(state.root_pos, state.root_yaw, yp["root_vel"], cfg.fps)
    target = L.target_pose(cfg, yp, kin_pos, kin_yaw, ground=L.ground_under(models, kin_pos))
    gp = L.world_positions(models.skeleton, target, cfg.root)
    rpos, ryaw = gp[cfg.root, jnp.array([0, 2])], L.facing_yaw(gp, cfg.pairs)
    positions, velocities = L.root_frame_motion(cfg, state, gp, rpos, ryaw, L.ground_under(models, rpos))
    phase = (L.phase_from_prediction(cfg, yp["phase_out"]) if spec.mode == "pae"
             else jnp.zeros_like(state.phase))
    new = L.next_state(cfg, state, key, yp, gp, rpos, ryaw, positions, velocities, phase)
    ph = contact_phase_update(spec, ph._replace(amp=amp_sum), state, gp, cfg.fps)
    return (new, ph), Rollout(gp, gp, rpos, ryaw, jnp.zeros((), bool), target.root_pos, target.rotations)


def contact_phase_update(spec: PFNNSpec, ph: PFNNPhase, state, gp: Array, fps: float) -> PFNNPhase:
    """Causal PFNN contact phase (module doc) of the generated world positions gp (J, 3); ``state``: the
    LoopState of frame i-1 (its frame and world_positions). Contacts as ``features.motion_features``
    (height under the standing height + 5 cm and horizontal speed under 0.6 m/s)."""
    fc = FeatureConfig()
    feet = np.asarray(spec.feet, np.int32)
    left = np.asarray(spec.feet_left, bool)
    h = gp[feet, 1]
    v = jnp.linalg.norm((gp[feet] - state.world_positions[feet])[:, jnp.array([0, 2])], axis=-1) * fps
    c = (h < jnp.asarray(spec.foot_rest, jnp.float32) + fc.contact_height_m) & (v < fc.contact_speed_mps)
    now = jnp.stack([jnp.any(c & left), jnp.any(c & ~left)])
    rising = now & ~ph.prev
    event = jnp.any(rising)
    target = jnp.where(rising[0], 0.0, jnp.pi)
    frame = state.frame.astype(jnp.float32)
    first = ph.last < 0
    step = jnp.mod(target - ph.last_phase, TWO_PI)
    step = jnp.where(step > 1e-6, step, TWO_PI)
    ev_phase = jnp.where(first, target, ph.last_phase + step)
    ev_rate = jnp.where(first, ph.rate, step / jnp.maximum(frame - ph.last, 1.0))
    return PFNNPhase(phi=jnp.where(event, jnp.mod(ev_phase, TWO_PI), jnp.mod(ph.phi + ph.rate, TWO_PI)),
                     rate=jnp.where(event, ev_rate, ph.rate), last=jnp.where(event, frame, ph.last),
                     last_phase=jnp.where(event, ev_phase, ph.last_phase), prev=now, amp=ph.amp)


def _pfnn_init_phase(models) -> PFNNPhase:
    c = models.config.layout.phase_channels
    return PFNNPhase(jnp.zeros(()), jnp.asarray(TWO_PI / models.config.fps, jnp.float32), jnp.asarray(-1.0),
                     jnp.zeros(()), jnp.zeros(2, bool), jnp.zeros(c))


def _loop_rollout(models, keys, start, yaw, controls) -> Rollout:
    init = L.batch_init(models, keys, start, yaw)
    _, out = L.batch_rollout(models, init, controls)
    return Rollout(out.sim_positions, out.target_positions, out.root_pos, out.root_yaw, out.failed,
                   out.sim_pose.root_pos, out.sim_pose.rotations, out.wrench)


def _pfnn_rollout(spec: PFNNSpec, models, keys, start, yaw, controls) -> Rollout:
    init = L.batch_init(models, keys, start, yaw)

    def one(s, c):
        _, out = jax.lax.scan(lambda cr, ct: pfnn_step(spec, models, cr, ct), (s, _pfnn_init_phase(models)), c)
        return out
    return jax.vmap(one)(init, controls)


# Module-level jits: every load of a model with the same static config and shapes reuses one compilation.
loop_rollout_jit = jax.jit(_loop_rollout)
pfnn_rollout_jit = jax.jit(_pfnn_rollout, static_argnums=0)


def _host_rollout(models, keys, start, yaw, controls) -> Rollout:
    """``_loop_rollout`` with C MuJoCo between the jitted network stages (``pomp_jax.realtime``)."""
    host = HostLoop(models, int(keys.shape[0]))
    _, out = host.rollout(host.init(keys, start, yaw), controls)
    return Rollout(out.sim_positions, out.target_positions, out.root_pos, out.root_yaw, out.failed,
                   out.sim_pose.root_pos, out.sim_pose.rotations, out.wrench)


def _mpc_rollout(models, keys, start, yaw, controls) -> Rollout:
    """``_host_rollout`` with the closed loop at root bound 0 (``realtime_mpc.mpc_loop``), one character after
    another (the loop runs one)."""
    outs = []
    for i in range(int(keys.shape[0])):
        ctrl = jax.tree_util.tree_map(lambda a: a[i:i + 1], controls)
        host = mpc_loop(models, ctrl)
        _, out = host.rollout(host.init(keys[i:i + 1], start[i:i + 1], yaw[i:i + 1]), ctrl)
        host.close()
        outs.append(out)
    out = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *outs)
    return Rollout(out.sim_positions, out.target_positions, out.root_pos, out.root_yaw, out.failed,
                   out.sim_pose.root_pos, out.sim_pose.rotations, out.wrench)


def make_rollout_fn(gen: Generator, physics: str = "mujoco", controller: str = "pd"):
    """``f(models, keys (B, 2), start_xz (B, 2), yaw (B,), controls (B, F, ...)) -> Rollout`` (jitted; with the
    dynamic module and ``physics="mujoco"`` the host loop of ``pomp_jax.realtime``, with ``controller`` "mpc" the
    closed loop at root bound 0 of ``pomp_jax.realtime_mpc``)."""
    if gen.kind in MODELS_WITH_LOOP:
        if gen.models.config.use_dynamics and physics == "mujoco":
            return _mpc_rollout if controller == "mpc" else _host_rollout
        return loop_rollout_jit
    return lambda *a: pfnn_rollout_jit(gen.pfnn, *a)


def run_generation(gen: Generator, batch: ClipBatch, cfg: EvalConfig) -> tuple[Rollout, dict]:
    """Roll out every clip of ``batch`` once (timed: compile + first call) and ``cfg.repeats`` more times
    for the runtime. Every character starts at the origin facing its clip's initial heading. Returns
    (Rollout as numpy, timing dict)."""
    models = gen.models
    b, f = batch.mask.shape
    s0 = L.init_state(models, jax.random.PRNGKey(0))
    rest_yaw = float(s0.root_yaw) if models.config.anchor == "simulated" else 0.0
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), b)
    start = jnp.zeros((b, 2), jnp.float32)
    yaw = jnp.asarray(batch.yaw0 - rest_yaw, jnp.float32)
    controls = jax.tree_util.tree_map(jnp.asarray, batch.controls)
    fn = make_rollout_fn(gen, cfg.physics, cfg.controller)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(models, keys, start, yaw, controls))
    first = time.perf_counter() - t0
    rt = runtime_per_frame(fn, models, keys, start, yaw, controls, frames_per_call=f, warmup=0,
                           repeats=cfg.repeats, jit=False)
    timing = {"compile_and_first_call_s": first, "runtime_ms": rt.median_ms,
              "runtime_ms_per_character": rt.median_ms / b, "runtime_repeats": rt.repeats,
              "characters_per_call": b, "device": rt.device}
    return jax.tree_util.tree_map(np.asarray, out), timing


__all__ = ["PFNNPhase", "Rollout", "pfnn_step", "contact_phase_update", "make_rollout_fn", "run_generation",
           "loop_rollout_jit", "pfnn_rollout_jit"]

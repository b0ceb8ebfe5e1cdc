"""The closed loop in real time: the loop's jitted kinematic and feedback stages around C MuJoCo.

``loop.rollout`` puts the whole frame, MJX included, into one jitted ``lax.scan`` (training-time research,
gradients, large vmapped batches on an accelerator). ``HostLoop`` runs, per frame,

1. ``loop.kinematic_stage`` for all B characters (one jitted, vmapped call): x_i -> y_i -> target pose;
2. ``sim.runner.CRunner.step``, all characters as one batch (``sim.cbatch``: worker threads): the same MJCF, controller (its float64 NumPy path), substeps, contact-impulse
   definition, pushes / pulls and fault reset as the MJX loop's ``MJXRunner``, with the loop's set-point
   conditioning (``loop.LoopConfig``: ``lift_targets``, ``track_velocity``, ``interpolate_targets``), the
   push schedule of the residual root limits (``push_residual_scale``, ``push_recover_s``) and the start ramp
   (for the first ``ramp_seconds`` the target is blended in from the simulated pose); the characters start
   with their lowest collider ``GROUND_CLEARANCE`` above the terrain;
3. ``loop.feedback_stage`` (one jitted, vmapped call): phase of the simulated pose and the next state.

``HostLoop(pipeline=True).rollout`` splits the batch in two halves and steps one half's physics while a worker
thread runs the other half's stages 3 and 1 (the same stages per character, reordered between the halves;
``tests/test_realtime_pipeline.py``). Nothing here is differentiable through the simulator, as in the jitted
loop. The state is a batched ``loop.LoopState`` whose ``sim`` field is None (the C state lives in this object); ``StepOutputs`` are
``loop.batch_rollout``'s, with a leading (B, F). ``tests/test_realtime.py`` checks the two loops agree.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import loop as L
from pomp_jax.controls import Controls
from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.sim.clearance import GROUND_CLEARANCE, blend_poses, clearance
from pomp_jax.sim.controller import SetPoint
from pomp_jax.sim.perturb import residual_scale_np
from pomp_jax.sim.pose import Pose, poses_to_qpos_np
from pomp_jax.sim.runner import CRunner, CState, SimOutput
from pomp_jax.sim.step import Sim

# module-level jits: every HostLoop of models with the same static config and shapes shares one compilation
_kinematic_batch = jax.jit(jax.vmap(L.kinematic_stage, in_axes=(None, 0, 0)))
_feedback_batch = jax.jit(jax.vmap(partial(L.feedback_stage, simulated=True), in_axes=(None, 0, 0, 0, 0, 0, None)))
_initial_poses = jax.jit(jax.vmap(L.initial_pose, in_axes=(None, 0, 0)))


def _take(tree, i: int):
    return None if tree is None else jax.tree_util.tree_map(lambda a: np.asarray(a)[i], tree)


def _rows(tree, index):
    """The characters ``index`` (a slice or index array) of a pytree with leading-B leaves (None stays None)."""
    return jax.tree_util.tree_map(lambda a: a[index], tree)


class HostLoop:
    """B characters of one ``LoopModels`` (physics on, ``models.sim`` set) stepped with C MuJoCo.

    >>> host = HostLoop(models, 2)
    >>> state = host.init(keys, root_xz, yaw, pushes=pushes)      # (B, ...) like loop.batch_init
    >>> state, out = host.rollout(state, controls)                 # controls (B, F, ...)
    """

    def __init__(self, models: L.LoopModels, characters: int = 1, *, lift_targets: bool | None = None,
                 ramp_seconds: float | None = None, track_velocity: str | None = None,
                 interpolate_targets: bool | None = None, threads: int | None = 1, pipeline: bool = False):
        """The set-point conditioning options default to ``models.config``'s (``loop.LoopConfig``
        lift_targets, ramp_seconds, track_velocity, interpolate_targets), so both loops run the same.
        ``threads``: the C runner's batch on this many threads (1: the calling thread, the default: Python's
        GIL makes more threads slower here; None: one per CPU core; 0: characters one after another).
        ``pipeline`` (B >= 2): ``rollout`` overlaps one half of the batch's physics with the other half's
        network stages (``_pipelined_rollout``); ``step`` is the same either way."""
        if models.sim is None or not models.config.use_dynamics:
            raise PompInputError("HostLoop needs models built with physics on (models.sim is None or "
                                 "use_dynamics is False); use loop.rollout for the kinematic-only ablation",
                                 field="models.sim")
        if characters < 1:
            raise PompInputError(f"characters={characters}; expected >= 1", field="characters")
        self.models = models
        self.characters = characters
        cfg = models.config
        self.lift_targets = cfg.lift_targets if lift_targets is None else bool(lift_targets)
        ramp_seconds = cfg.ramp_seconds if ramp_seconds is None else float(ramp_seconds)
        track_velocity = cfg.track_velocity if track_velocity is None else track_velocity
        interpolate = cfg.interpolate_targets if interpolate_targets is None else bool(interpolate_targets)
        self.ramp_frames = int(round(ramp_seconds * cfg.fps))
        self.runner = CRunner.from_sim(models.sim, characters, terrain=models.terrain, faults=cfg.faults,
                                       setpoint=SetPoint(self.lift_targets, track_velocity, interpolate),
                                       threads=threads)
        self.cstate: CState | None = None
        self.last_targets: Pose | None = None        # (B, ...) the target poses the last step gave the simulator
        self.targets: list[Pose] | None = None       # set to a list: every frame's target poses appended (B, ...)
        h = characters // 2                          # the halves of a pipelined rollout: (rows, runner) each,
        self._parts = None if not pipeline or h == 0 else tuple(  # the same engines as ``runner``'s
            (p, self.runner.part(p)) for p in (slice(0, h), slice(h, characters)))
        # init_state without an MJX state (the C simulators hold it)
        self._init_models = replace(models, config=replace(models.config, use_dynamics=False))
        # what the jitted stages read of the simulator is its static meta: without the MJX model's hundreds of
        # leaves each call flattens a small pytree; device_put once, so that NumPy leaves (a loaded model's
        # weights) are not copied to the device on every call
        self._stage_models = jax.device_put(replace(models, sim=Sim(None, None, None, models.sim.meta)))

    def init(self, keys: jax.Array, root_xz, yaw, pushes=None, pull=None) -> L.LoopState:
        """Batched initial state (keys (B, 2), root_xz (B, 2), yaw (B,), optional batched pushes / pull);
        resets every simulator to its character's initial pose."""
        b = self.characters
        root_xz = jnp.asarray(root_xz, jnp.float32)
        yaw = jnp.asarray(yaw, jnp.float32)
        check_shape("root_xz", root_xz, (b, 2))
        check_shape("yaw", yaw, (b,))
        state = L.batch_init(self._init_models, keys, root_xz, yaw, pushes=pushes, pull=pull)
        poses = _initial_poses(self.models, root_xz, yaw)
        starts = [Pose(np.asarray(poses.root_pos[i]), np.asarray(poses.rotations[i])) for i in range(b)]
        if self.lift_targets:
            starts = [self._on_ground(p) for p in starts]
        self.cstate = self.runner.reset(Pose(np.stack([p.root_pos for p in starts]),
                                             np.stack([p.rotations for p in starts])))
        return state

    def _on_ground(self, pose: Pose) -> Pose:
        """The pose moved vertically so the colliders' lowest point is ``GROUND_CLEARANCE`` above the terrain."""
        meta = self.models.sim.meta
        q = poses_to_qpos_np(meta.pose_map, np.asarray(pose.root_pos, np.float64)[None],
                             np.asarray(pose.rotations, np.float64)[None])
        c = float(clearance(meta.mj_model, q, meta.collider_geoms, self.models.terrain)[0])
        root = np.asarray(pose.root_pos, np.float64).copy()
        root[1] += GROUND_CLEARANCE - c
        return Pose(root, np.asarray(pose.rotations, np.float64))

    def step(self, state: L.LoopState, controls_t: Controls) -> tuple[L.LoopState, L.StepOutputs]:
        """One frame for all characters; controls_t with a leading B."""
        ks = _kinematic_batch(self._stage_models, state, controls_t)
        roots, rots = np.asarray(ks.target.root_pos, np.float64), np.asarray(ks.target.rotations, np.float64)
        o = self._simulate(self.runner, self.cstate, state, np.asarray(state.frame), roots, rots)
        self._record(self.last_targets)
        return self._feedback(state, ks, o)

    def _simulate(self, runner: CRunner, cstate: CState, state: L.LoopState, frames: np.ndarray, roots: np.ndarray,
                  rots: np.ndarray) -> SimOutput:
        """The physics of one frame for the characters of ``runner`` / ``cstate`` (``state`` theirs, ``frames``
        (b,) their loop frames): the start ramp on the target pose ``roots`` (b, 3), ``rots`` (b, J, 4)
        (float64), the push schedule's root scales, one runner step; the targets stepped toward are left in
        ``self.last_targets`` (this part's)."""
        cfg = self.models.config
        ramp = np.flatnonzero(frames < self.ramp_frames)
        if ramp.size:                               # blended in from the simulated pose (weight 1 - w)
            current = cstate.poses()
            roots, rots = roots.copy(), rots.copy()
            w = (frames[ramp, None] + 1.0) / (self.ramp_frames + 1)                      # (n, 1)
            t = blend_poses(Pose(current.root_pos[ramp], current.rotations[ramp]), Pose(roots[ramp], rots[ramp]), w)
            roots[ramp], rots[ramp] = t.root_pos, t.rotations
        scales = None
        if state.pushes is not None:
            sim_frames = cstate.frame
            scales = np.array([residual_scale_np(_take(state.pushes, i), int(sim_frames[i]), cfg.push_recover_frames,
                                                 cfg.push_residual_scale) for i in range(runner.characters)])
        self.last_targets = Pose(roots, rots)
        _, o = runner.step(cstate, self.last_targets, state.pushes, state.pull, root_scale=scales)
        return o

    def _feedback(self, state: L.LoopState, ks, o: SimOutput) -> tuple[L.LoopState, L.StepOutputs]:
        """The feedback stage (dispatched, not waited for) of the simulated frame ``o``."""
        root, rot, imps, failed = jax.device_put((np.asarray(o.pose.root_pos, np.float32),      # one transfer
                                                  np.asarray(o.pose.rotations, np.float32),
                                                  np.asarray(o.impulses, np.float32), np.asarray(o.failed)))
        state, out = _feedback_batch(self._stage_models, state, ks, Pose(root, rot), imps, failed, None)
        return state, out._replace(wrench=o.wrench)

    def _record(self, targets: Pose) -> None:
        if self.targets is not None:
            self.targets.append(targets)

    def rollout(self, state: L.LoopState, controls: Controls) -> tuple[L.LoopState, L.StepOutputs]:
        """``step`` over the frames of ``controls`` (leading (B, F)); outputs stacked to (B, F, ...). With
        ``pipeline`` (and B >= 2) the two halves of the batch overlap (``_pipelined_rollout``)."""
        check_shape("controls.velocity", controls.velocity, (self.characters, None, 2))
        controls = jax.device_get(controls)          # sliced per frame on the host (no op compiled per index)
        if self._parts is not None:
            return self._pipelined_rollout(state, controls)
        frames = controls.velocity.shape[1]
        outs = []
        for t in range(frames):
            state, out = self.step(state, jax.tree_util.tree_map(lambda a: a[:, t], controls))
            outs.append(jax.device_get(out))
        stacked = jax.tree_util.tree_map(lambda *a: np.stack(a, 1), *outs) if outs else None
        return state, stacked

    def _pipelined_rollout(self, state: L.LoopState, controls: Controls) -> tuple[L.LoopState, L.StepOutputs]:
        """``rollout`` with the batch in two halves whose frames interleave: while the calling thread steps
        one half's physics (C MuJoCo), one worker thread runs the other half's feedback stage of the frame
        just simulated and its kinematic stage of the next frame (XLA releases the GIL, ``mj_step`` too).
        Per character the same stages in the same order as ``step``; only which half is computed when
        changes (and the jitted stages see batches of B / 2)."""
        frames, parts = controls.velocity.shape[1], [p for p, _ in self._parts]
        runners = [r for _, r in self._parts]
        cstates = [CState(self.cstate.sims[p]) for p in parts]
        states = [_rows(state, p) for p in parts]
        ctrl = [_rows(controls, p) for p in parts]
        outs = [[None, None] for _ in range(frames)]
        roots = np.zeros((frames, self.characters, 3))
        rots = np.zeros((frames, self.characters, self.models.config.layout.num_joints, 4))

        def network(j: int, t: int, ks, o: SimOutput | None):
            """Half j: the feedback stage of frame t - 1 (simulated as ``o``), then the kinematic stage of frame
            t; returns its target pose (float64) and loop frames, on the host."""
            if o is not None:
                states[j], out = self._feedback(states[j], ks, o)
                outs[t - 1][j] = jax.device_get(out)
            if t == frames:
                return None
            ks = _kinematic_batch(self._stage_models, states[j], jax.tree_util.tree_map(lambda a: a[:, t], ctrl[j]))
            return ks, (np.asarray(ks.target.root_pos, np.float64), np.asarray(ks.target.rotations, np.float64),
                        np.asarray(states[j].frame))

        with ThreadPoolExecutor(1) as pool:
            jobs = [pool.submit(network, j, 0, None, None) for j in range(2)]
            for t in range(frames):
                for j, p in enumerate(parts):
                    ks, (r, q, f) = jobs[j].result()
                    o = self._simulate(runners[j], cstates[j], states[j], f, r, q)
                    roots[t, p], rots[t, p] = self.last_targets
                    jobs[j] = pool.submit(network, j, t + 1, ks, o)
            for job in jobs:
                job.result()
        targets = [Pose(roots[t], rots[t]) for t in range(frames)]
        for pose in targets:
            self._record(pose)
        if targets:
            self.last_targets = targets[-1]
        state = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *states)
        if not frames:
            return state, None
        joined = [jax.tree_util.tree_map(lambda *a: np.concatenate(a), *o) for o in outs]
        return state, jax.tree_util.tree_map(lambda *a: np.stack(a, 1), *joined)

    def network_step(self, state: L.LoopState, controls_t: Controls,
                     models: L.LoopModels | None = None) -> tuple[L.LoopState, L.StepOutputs]:
        """``step`` without the simulator: both jitted stages for the batch, the target pose fed back as the
        simulated one with zero impulses (the network's share of a frame; the simulators are not touched).
        ``models``: the stages' models (default this loop's; e.g. with another phase feedback)."""
        models = self._stage_models if models is None else models
        ks = _kinematic_batch(models, state, controls_t)
        imps = jnp.zeros((self.characters, self.models.config.layout.num_colliders, 3))
        return _feedback_batch(models, state, ks, ks.target, imps, jnp.zeros((self.characters,), bool), None)

    def close(self) -> None:
        """Stop the C runners' worker threads."""
        self.runner.close()
        for _, runner in self._parts or ():
            runner.close()

    def warmup(self, state: L.LoopState, controls_t: Controls) -> float:
        """Compile both stages (returns seconds) for the batch and, with ``pipeline``, its halves, without
        advancing ``state`` or the simulators."""
        t0 = time.perf_counter()
        for rows in [slice(None)] + [p for p, _ in self._parts or ()]:
            st, ct = _rows(state, rows), _rows(controls_t, rows)
            ks = _kinematic_batch(self._stage_models, st, ct)
            n = ks.target.root_pos.shape[0]
            imps = jnp.zeros((n, self.models.config.layout.num_colliders, 3))
            jax.block_until_ready(_feedback_batch(self._stage_models, st, ks, ks.target, imps, jnp.zeros((n,), bool),
                                                  None))
        return time.perf_counter() - t0


__all__ = ["HostLoop"]

"""The closed loop in real time: the loop's jitted kinematic and feedback stages around C MuJoCo.

``loop.rollout`` puts the whole frame, MJX included, into one jitted ``lax.scan``: the form for training-time
research, gradients and large vmapped batches on an accelerator. On a CPU, and for one or a few interactive
characters, it has two costs: XLA needs minutes to compile MJX's step, and MJX's per-step overhead keeps one
character near 50 frames/s. The paper's own runtime has the same split as this module: the networks run
apart from the physics engine (Unity's PhysX there).

``HostLoop`` runs, per frame,

1. ``loop.kinematic_stage`` for all B characters (one jitted, vmapped call): x_i -> y_i -> target pose;
2. one ``CSim.guarded_step`` per character: the same MJCF, PD law (float64 twin), substeps, contact-impulse
   definition, pushes / pulls and fault reset as ``sim_step`` / ``guarded_step`` (``tests/test_realtime.py``
   checks the two agree). The simulator's set point is conditioned in four ways, all on by default and
   read from ``loop.LoopConfig`` (``lift_targets``, ``track_velocity="root"``, ``ramp_seconds``,
   ``interpolate_targets``), exactly as the MJX loop conditions it (``tests/test_realtime.py`` checks the two
   loops agree with them on): the set point moves from the previous frame's target to this one over the
   substeps (as ``pomp simulate`` tracks the mocap; a target held for the whole frame leads the body by up to
   a frame and saturates the root residual); around a push the residual root limits follow the push
   schedule (``LoopConfig.push_residual_scale``, ``push_recover_s``); the root residual damps toward the
   target's horizontal and yaw velocity (finite difference of consecutive targets, as
   ``pomp simulate`` tracks the mocap; damping toward rest, with its kd of ~2,400 N s/m, held a walking
   character in place; the joints and the root height keep damping toward rest, because the finite
   differences of a generator's frame-to-frame jitter turned into kicks that threw the character 4 m up);
   the characters start with
   their lowest collider on the terrain, and a target pose whose colliders would sink below the terrain is
   lifted just enough (as ``pomp simulate`` does with the mocap): a stiff PD target in the ground makes the
   contact solver launch the body. And for the first ``ramp_seconds`` (0.5 s) the target is blended in from
   the simulated pose: the network's first outputs from the artificial rest state differ from the rest pose
   by up to 40 degrees at the knees, which the stiff PD turns into a kick that sent the character 1 m up;
3. ``loop.feedback_stage`` (one jitted, vmapped call): phase of the simulated pose and the next state.

Nothing here is differentiable through the simulator, exactly as in the jitted loop (where the simulator sits
behind ``stop_gradient``). The state is a batched ``loop.LoopState`` whose ``sim`` field is None (the C
simulators live in this object); ``StepOutputs`` are the same as ``loop.batch_rollout``'s, with a leading
(B, F).
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import loop as L
from pomp_jax.controls import Controls
from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.sim.clearance import GROUND_CLEARANCE   # m, lowest collider above the terrain at the start
from pomp_jax.sim.cmujoco import CSim
from pomp_jax.sim.perturb import residual_scale_np
from pomp_jax.sim.pose import Pose


# module-level jits: every HostLoop of models with the same static config and shapes shares one compilation
_kinematic_batch = jax.jit(jax.vmap(L.kinematic_stage, in_axes=(None, 0, 0)))
_feedback_batch = jax.jit(jax.vmap(partial(L.feedback_stage, simulated=True), in_axes=(None, 0, 0, 0, 0, 0, None)))
_initial_poses = jax.jit(jax.vmap(L.initial_pose, in_axes=(None, 0, 0)))


def _blend(a: Pose, b: Pose, w: float) -> Pose:
    """(1 - w) a + w b: root positions linearly, rotations by slerp (numpy, one pose)."""
    from pomp_jax.motion import rotations as R

    return Pose((1 - w) * np.asarray(a.root_pos, np.float64) + w * np.asarray(b.root_pos, np.float64),
                np.asarray(R.quat_slerp(np.asarray(a.rotations, np.float64), np.asarray(b.rotations, np.float64), w),
                           np.float64))


def _take(tree, i: int):
    return None if tree is None else jax.tree_util.tree_map(lambda a: np.asarray(a)[i], tree)


class HostLoop:
    """B characters of one ``LoopModels`` (physics on, ``models.sim`` set) stepped with C MuJoCo.

    >>> host = HostLoop(models, 2)
    >>> state = host.init(keys, root_xz, yaw, pushes=pushes)      # (B, ...) like loop.batch_init
    >>> state, out = host.rollout(state, controls)                 # controls (B, F, ...)
    """

    def __init__(self, models: L.LoopModels, characters: int = 1, *, lift_targets: bool | None = None,
                 ramp_seconds: float | None = None, track_velocity: str | None = None,
                 interpolate_targets: bool | None = None):
        """The set-point conditioning options default to ``models.config``'s (``loop.LoopConfig``
        lift_targets, ramp_seconds, track_velocity, interpolate_targets), so both loops run the same."""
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
        self.sims = [CSim(models.sim, terrain=models.terrain, lift_targets=self.lift_targets,
                          track_velocity=track_velocity, interpolate_targets=interpolate)
                     for _ in range(characters)]
        # init_state without an MJX state (the C simulators hold it)
        self._init_models = replace(models, config=replace(models.config, use_dynamics=False))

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
        for i, s in enumerate(self.sims):
            pose = Pose(np.asarray(poses.root_pos[i]), np.asarray(poses.rotations[i]))
            s.reset(self._on_ground(pose) if self.lift_targets else pose)
        return state

    @staticmethod
    def _ramp(sim: CSim, target: Pose, w: float) -> Pose:
        """The target blended from the simulator's current pose (weight 1 - w; slerp per joint)."""
        from pomp_jax.motion import rotations as R
        from pomp_jax.sim.pose import qpos_to_poses_np

        root, rot = qpos_to_poses_np(sim.pm, sim.data.qpos[None].copy())
        return _blend(Pose(root[0], rot[0]), target, w)

    def _on_ground(self, pose: Pose) -> Pose:
        """The pose moved vertically so the colliders' lowest point is ``GROUND_CLEARANCE`` above the terrain
        (a reference pose from a clip stands a few cm into or above this character's ground; started
        there, the contact solver would launch or drop it)."""
        from pomp_jax.sim.pose import poses_to_qpos_np
        from pomp_jax.sim.clearance import clearance

        meta = self.models.sim.meta
        q = poses_to_qpos_np(meta.pose_map, np.asarray(pose.root_pos, np.float64)[None],
                             np.asarray(pose.rotations, np.float64)[None])
        c = float(clearance(meta.mj_model, q, meta.collider_geoms, self.models.terrain)[0])
        root = np.asarray(pose.root_pos, np.float64).copy()
        root[1] += GROUND_CLEARANCE - c
        return Pose(root, np.asarray(pose.rotations, np.float64))

    def step(self, state: L.LoopState, controls_t: Controls) -> tuple[L.LoopState, L.StepOutputs]:
        """One frame for all characters; controls_t with a leading B."""
        ks = _kinematic_batch(self.models, state, controls_t)
        tgt_root, tgt_rot = np.asarray(ks.target.root_pos), np.asarray(ks.target.rotations)
        roots, rots, imps, failed = [], [], [], []
        frames = np.asarray(state.frame)
        cfg = self.models.config
        for i, s in enumerate(self.sims):
            target = Pose(tgt_root[i], tgt_rot[i])
            if frames[i] < self.ramp_frames:
                target = self._ramp(s, target, (frames[i] + 1) / (self.ramp_frames + 1))
            pushes = _take(state.pushes, i)
            scale = residual_scale_np(pushes, s.frame, cfg.push_recover_frames, cfg.push_residual_scale)
            pose, imp, bad = s.guarded_step(target, pushes, _take(state.pull, i), cfg.faults, root_scale=scale)
            roots.append(pose.root_pos)
            rots.append(pose.rotations)
            imps.append(imp)
            failed.append(bad)
        fed = Pose(jnp.asarray(np.stack(roots), jnp.float32), jnp.asarray(np.stack(rots), jnp.float32))
        return _feedback_batch(self.models, state, ks, fed, jnp.asarray(np.stack(imps), jnp.float32),
                        jnp.asarray(failed), None)

    def rollout(self, state: L.LoopState, controls: Controls) -> tuple[L.LoopState, L.StepOutputs]:
        """``step`` over the frames of ``controls`` (leading (B, F)); outputs stacked to (B, F, ...)."""
        check_shape("controls.velocity", controls.velocity, (self.characters, None, 2))
        frames = controls.velocity.shape[1]
        outs = []
        for t in range(frames):
            state, out = self.step(state, jax.tree_util.tree_map(lambda a: a[:, t], controls))
            outs.append(jax.device_get(out))
        stacked = jax.tree_util.tree_map(lambda *a: np.stack(a, 1), *outs) if outs else None
        return state, stacked

    def warmup(self, state: L.LoopState, controls_t: Controls) -> float:
        """Compile both stages (returns seconds) without advancing ``state`` or the simulators."""
        import time

        t0 = time.perf_counter()
        ks = _kinematic_batch(self.models, state, controls_t)
        jax.block_until_ready(ks)
        fed = ks.target
        imps = jnp.zeros((self.characters, self.models.config.layout.num_colliders, 3))
        jax.block_until_ready(_feedback_batch(self.models, state, ks, fed, imps, jnp.zeros((self.characters,), bool),
                                       None))
        return time.perf_counter() - t0


__all__ = ["HostLoop"]

"""The closed loop at root bound 0 with the sampling MPC (issue 19): the network commits to its targets a horizon
ahead and ``sim.mpc.SamplingMPC`` tracks that committed future in C MuJoCo, no root assist.

``BufferedLoop`` (a ``realtime.HostLoop``): the network's stages run as a chain of their own ``horizon`` frames
ahead of the simulator (the kinematic stage; the feedback stage fed the chain's own target as if tracked, or, with
``predicted``, the MPC's best rollout at the horizon's end: the simulated pose and contact impulses H frames ahead);
frame t's simulator target is the one the chain made ``horizon`` frames earlier, and ``runner.future`` holds the
next ``horizon`` committed targets, which ``sim.mpc_runner.MPCRunner`` tracks (the root's 6 dofs get exactly 0; a
user's push or pull reaches the character's steps, never the rollouts). ``pomp demo`` runs these by default;
``experiments/closed_loop_mpc.py`` runs them with its research arms. Measured in docs/physics.md ("The MPC in the
closed loop"): about 10 frames/s here, so not real time.
"""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pomp_jax.realtime import HostLoop, _feedback_batch, _kinematic_batch
from pomp_jax.sim.character import C2M
from pomp_jax.sim.clearance import blend_poses
from pomp_jax.sim.contacts import c_geom_contact_forces
from pomp_jax.sim.mpc import MPCConfig
from pomp_jax.sim.mpc_runner import MPCRunner
from pomp_jax.sim.pose import Pose, poses_to_qpos_np, qpos_to_poses_np
from pomp_jax.sim.runner import SimOutput


# the closed loop's MPC: the replay's planner with the package PD's own gains as its plant (the compliant plant of
# the replay falls sooner in this loop), the replay's failure distance, and the bodies scored about their root's
# horizontal position (``sampling.score``'s relative): a pushed character is not failed for being off its reference,
# and the root and centre-of-mass terms still pull it back (docs/physics.md, "The closed loop at root bound 0")
CLOSED_LOOP_MPC = MPCConfig(leg_kp=0.0, foot_kp=0.0, torso_kp=0.0)
CLOSED_LOOP_FAIL_DISTANCE = 0.5
CLOSED_LOOP_RELATIVE = True


def mpc_loop(models, controls, resync_distance: float = 0.0) -> BufferedLoop:
    """The closed loop at root bound 0 for ONE character (``pomp demo``'s default, ``pomp eval --controller mpc``):
    a ``BufferedLoop`` whose chain feeds back its predicted phase, ``CLOSED_LOOP_MPC.horizon`` frames ahead, and
    whose runner is ``MPCRunner`` with the settings above. ``controls`` (1, F, ...): the whole run's (the chain
    runs ahead of the simulator)."""
    host = BufferedLoop(models, controls, CLOSED_LOOP_MPC.horizon, chain_phase="predicted",
                        resync_distance=resync_distance)
    host.runner = MPCRunner(host.runner, np.asarray(models.sim.kp), CLOSED_LOOP_MPC, "buffer",
                            CLOSED_LOOP_FAIL_DISTANCE, relative=CLOSED_LOOP_RELATIVE)
    return host


def mpc_loop_record() -> dict:
    """What a metrics JSON records of ``mpc_loop``'s settings."""
    return {**{k: getattr(CLOSED_LOOP_MPC, k) for k in CLOSED_LOOP_MPC.__dataclass_fields__},
            "fail_distance_m": CLOSED_LOOP_FAIL_DISTANCE, "relative": CLOSED_LOOP_RELATIVE}


def ramped_qpos(loop: HostLoop, current: Pose, frame: int, target: Pose) -> np.ndarray:
    """qpos (nq,) of the batch-of-one ``target`` at loop frame ``frame``, blended from the simulated pose
    ``current`` over the start ramp as ``HostLoop._simulate`` will blend it."""
    root, rot = np.asarray(target.root_pos, np.float64), np.asarray(target.rotations, np.float64)
    if frame < loop.ramp_frames:
        w = np.array([[(frame + 1.0) / (loop.ramp_frames + 1)]])
        b = blend_poses(Pose(current.root_pos, current.rotations), Pose(root, rot), w)
        root, rot = np.asarray(b.root_pos), np.asarray(b.rotations)
    return poses_to_qpos_np(loop.models.sim.meta.pose_map, root, rot)[0]


def chain_models(models, chain_phase: str):
    """The stage models of a network chain run ahead of the simulator: with ``chain_phase`` "predicted" the chain
    feeds its own predicted phase back, as kinematic-only rollouts do (``loop.runs_phase_module``); "module": as
    given."""
    return (replace(models, config=replace(models.config, use_phase_module=False)) if chain_phase == "predicted"
            else models)


class BufferedLoop(HostLoop):
    """``HostLoop`` that commits to its targets ``horizon`` frames ahead (the ``buffer`` reference): the network
    stages run as a chain of their own (``HostLoop.network_step``: the target fed back as if tracked, zero
    impulses), ``horizon`` frames ahead of the simulator; frame t's simulator target is the one the chain made
    ``horizon`` frames earlier, and ``runner.future`` holds the next ``horizon`` committed targets, so the MPC's
    horizon is the future that will come, as in the replay. The simulator reaches the network only through this
    loop's outputs (no feedback): what it measures is whether the MPC carries the loop's own motion, given a
    latency of ``horizon`` frames. The start ramp blends the committed targets from the simulated pose as
    ``_simulate`` does."""

    def __init__(self, models, controls, horizon: int, predicted: bool = False, prewarm: int = 0,
                 ground_feedback: bool = False, chain_phase: str = "module", resync_distance: float = 0.0):
        super().__init__(models, 1)
        self._sync_models = self._stage_models          # a restart projects the simulated pose with the phase module
        self._stage_models = chain_models(self._stage_models, chain_phase)
        self.chain_phase = chain_phase
        self.controls, self.horizon = jax.device_get(controls), int(horizon)
        if prewarm == 1:
            raise ValueError("BufferedLoop: prewarm needs 0 or at least 2 frames (the start velocity is a difference)")
        self.predicted, self.prewarm, self.ground_feedback = bool(predicted), int(prewarm), bool(ground_feedback)
        self.queue: list | None = None              # [(chain state before, kinematic stage output)] per frame
        self.chain = None
        if resync_distance < 0:
            raise ValueError(f"BufferedLoop: resync_distance={resync_distance}; expected >= 0 (0: never)")
        self.resync_distance = float(resync_distance)
        self.resyncs: list[int] = []                # the frames whose simulated pose restarted the chain

    def _kinematic(self, t: int):
        F = self.controls.velocity.shape[1]
        ct = jax.tree_util.tree_map(lambda a: jnp.asarray(a[:, min(t, F - 1)]), self.controls)
        self.queue.append((self.chain, _kinematic_batch(self._stage_models, self.chain, ct)))

    def _feed(self, pose: Pose | None = None, imps=None):
        """The feedback stage of the queue's last frame: its own target as if tracked (``pose`` None, zero
        impulses) or the given simulated pose and impulses (the MPC's predicted rollout)."""
        before, ks = self.queue[-1]
        if pose is None and self.ground_feedback:      # the target moved vertically onto the ground, as a body stands
            g = self._on_ground(Pose(np.asarray(ks.target.root_pos, np.float64)[0],
                                     np.asarray(ks.target.rotations, np.float64)[0]))
            pose = Pose(g.root_pos[None], g.rotations[None])
            self.queue[-1] = (before, ks._replace(target=Pose(jnp.asarray(pose.root_pos, jnp.float32),
                                                              jnp.asarray(pose.rotations, jnp.float32))))
            before, ks = self.queue[-1]
        pose = ks.target if pose is None else Pose(jnp.asarray(pose.root_pos, jnp.float32),
                                                   jnp.asarray(pose.rotations, jnp.float32))
        imps = jnp.zeros((1, self.models.config.layout.num_colliders, 3)) if imps is None else jnp.asarray(
            imps, jnp.float32)
        self.chain, _ = _feedback_batch(self._stage_models, before, ks, pose, imps, jnp.zeros((1,), bool), None)

    def _advance(self, t: int):
        self._kinematic(t)
        self._feed()

    def step(self, state, controls_t):
        t = int(np.asarray(state.frame)[0])
        if self.queue is None:
            self.queue, self.chain = [], state
            if self.prewarm:                 # the chain first runs standing (zero speed), the character put in its pose
                still = self.controls._replace(velocity=np.zeros_like(self.controls.velocity))
                keep, self.controls = self.controls, still
                for h in range(self.prewarm):
                    self._advance(0)
                self.controls = keep
                (_, ka), (_, kb) = self.queue[-2], self.queue[-1]
                self.queue = []
                pm = self.models.sim.meta.pose_map
                qa, qb = (poses_to_qpos_np(pm, np.asarray(k.target.root_pos, np.float64),
                                           np.asarray(k.target.rotations, np.float64))[0] for k in (ka, kb))
                m = self.runner.m
                qb = self.runner.csim._lift(qb.copy())
                v = np.zeros(m.nv)
                mujoco.mj_differentiatePos(m, v, 1.0 / self.models.config.fps, self.runner.csim._lift(qa.copy()), qb)
                root, rot = qpos_to_poses_np(pm, qb[None])
                self.cstate = self.runner.reset(Pose(root, rot), v[None])
            for h in range(self.horizon - 1):
                self._advance(h)
            self._kinematic(self.horizon - 1)          # fed back after the first plan
        current = self.cstate.poses()
        self.runner.future = np.stack([ramped_qpos(self, current, t + h, ks.target)
                                       for h, (_, ks) in enumerate(self.queue)])
        before, ks = self.queue.pop(0)
        roots, rots = np.asarray(ks.target.root_pos, np.float64), np.asarray(ks.target.rotations, np.float64)
        o = self._simulate(self.runner, self.cstate, state, np.asarray(state.frame), roots, rots)
        self._record(self.last_targets)
        _, out = self._feedback(before, ks, o)       # this frame's outputs
        if self._deviates(out, t):                   # the network sees the simulated pose: the chain restarts there
            self._resync(before, ks, o, t)
            return state._replace(frame=state.frame + 1), out
        if self.predicted:                           # the last queued frame fed back with the MPC's prediction
            d = self.runner.mpc.predicted
            pose = Pose(*qpos_to_poses_np(self.models.sim.meta.pose_map, np.array(d.qpos)[None]))
            imps = (c_geom_contact_forces(self.runner.m, d)[self.runner.geoms] * self.runner.m.opt.timestep
                    * self.runner.K) @ C2M
            self._feed(pose, imps[None])
        else:
            self._feed()
        self._kinematic(t + self.horizon)
        return state._replace(frame=state.frame + 1), out

    def _deviates(self, out, t: int) -> bool:
        """Whether frame t's simulated joints are on average more than ``resync_distance`` (m) from the committed
        target's, and the last restart is at least ``horizon`` frames back (its chain fully committed; never with
        ``resync_distance`` 0)."""
        if not self.resync_distance or (self.resyncs and t - self.resyncs[-1] < self.horizon):
            return False
        gap = np.linalg.norm(np.asarray(out.sim_positions) - np.asarray(out.target_positions), axis=-1).mean()
        return bool(gap > self.resync_distance)

    def _resync(self, before, ks, o: SimOutput, t: int) -> None:
        """Restart the chain from frame t's simulated pose and impulses (the feedback stage with the phase encoding
        module projecting the simulated pose onto the phase manifold, as the paper's loop does every frame) and
        commit the next ``horizon`` frames from there."""
        root, rot, imps = (jnp.asarray(a, jnp.float32) for a in (o.pose.root_pos, o.pose.rotations, o.impulses))
        self.chain, _ = _feedback_batch(self._sync_models, before, ks, Pose(root, rot), imps, jnp.zeros((1,), bool),
                                        None)
        self.queue = []
        for f in range(t + 1, t + self.horizon):
            self._advance(f)
        self._kinematic(t + self.horizon)
        self.resyncs.append(t)


__all__ = ["CLOSED_LOOP_FAIL_DISTANCE", "CLOSED_LOOP_MPC", "CLOSED_LOOP_RELATIVE", "BufferedLoop", "chain_models",
           "mpc_loop", "mpc_loop_record", "ramped_qpos"]

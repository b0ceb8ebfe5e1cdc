"""One frame of the closed loop and its scans: init, kinematic stage, simulator, feedback stage (module doc of
``pomp_jax.loop``)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.controls import Controls, blend_trajectory
from pomp_jax.errors import check_shape
from pomp_jax.kinematic.model import kinematic_apply
from pomp_jax.loop.geometry import (advance_root, facing_yaw, heading, ring_ordered, ring_write,
                                     rotate_xz, rotate_y, world_positions, wrap_angle)
from pomp_jax.loop.phase import future_targets, phase_from_params, phase_from_prediction, smooth_phase
from pomp_jax.loop.types import LoopConfig, LoopModels, LoopState, StepOutputs
from pomp_jax.motion import rotations as R
from pomp_jax.motion.layout import assemble, split
from pomp_jax.phase.window import inference_window, phase_variables
from pomp_jax.sim.clearance import blend_poses, on_ground
from pomp_jax.sim.contacts import impulses_in_root_frame
from pomp_jax.sim.controller import SetPoint
from pomp_jax.sim.perturb import Pull, Pushes, residual_scale
from pomp_jax.sim.pose import Pose, qpos_to_pose, root_world_rotation
from pomp_jax.sim.runner import MJXRunner
from pomp_jax.sim.step import sim_init
from pomp_jax.sim.terrain import height_at, terrain_features


# ----------------------------------------------------------------------------------------------- state
def init_state(models: LoopModels, key: jax.Array, root_xz=(0.0, 0.0), yaw=0.0, *,
               pushes: Pushes | None = None, pull: Pull | None = None) -> LoopState:
    """A character standing in its rest pose at canonical (x, z) = ``root_xz`` facing ``yaw`` (radians
    about +Y), at rest: zero velocities, phase and impulses, a stationary trajectory history. vmappable
    (e.g. ``jax.vmap(lambda k, p, a: init_state(models, k, p, a))``). Jitted, so the state's arrays are
    committed like the ones a jitted rollout returns (continuing from a returned state does not recompile)."""
    return _init_state_jit(models, key, jnp.asarray(root_xz, jnp.float32), jnp.asarray(yaw, jnp.float32),
                           pushes, pull)


def ground_under(models: LoopModels, xz: jax.Array) -> jax.Array:
    """Terrain height (m) under canonical ``xz`` (..., 2): the root frame origin's height (0 without a
    terrain; the dataset's convention, ``features.root_frame_origin``)."""
    if models.terrain is None:
        return jnp.zeros(jnp.shape(xz)[:-1])
    return height_at(models.terrain, xz)


def initial_pose(models: LoopModels, root_xz, yaw) -> Pose:
    """The rest pose standing at canonical (x, z) = ``root_xz`` with its facing (``facing_yaw``, the root
    frame's heading) at ``yaw`` (canonical world Pose): the pose ``init_state`` starts the character (and its
    simulator) in. The rest pose's own heading (a reference pose taken from a clip need not face +Z) is
    turned out first, so ``yaw`` = 0 faces +Z whatever the reference pose."""
    cfg = models.config
    yaw = jnp.asarray(yaw, jnp.float32)
    xz = jnp.asarray(root_xz, jnp.float32)
    rest = models.rest_pose
    rot = rest.rotations
    root_world = rot[cfg.root]
    pm = models.sim.meta.pose_map if models.sim is not None else None
    if pm is not None and pm.ancestors:
        root_world = root_world_rotation(pm, rot)
        rot = rot.at[np.asarray(pm.ancestors)].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
    own = facing_yaw(world_positions(models.skeleton, Pose(rest.root_pos, rot.at[cfg.root].set(root_world)),
                                      cfg.root), cfg.pairs)
    yaw = yaw - own
    rot = rot.at[cfg.root].set(R.quat_mul(R.yaw_to_quat(yaw), root_world))
    # the root joint right above root_xz at its rest height (a reference pose taken from a clip keeps the
    # clip's horizontal position, which is not an offset to carry over)
    p0 = jnp.asarray(rest.root_pos, jnp.float32)
    return Pose(jnp.stack([xz[0], ground_under(models, xz) + p0[1], xz[1]]), rot)


def _init_state(models: LoopModels, key: jax.Array, root_xz, yaw, pushes, pull) -> LoopState:
    cfg = models.config
    lay = cfg.layout
    j = lay.num_joints
    yaw = jnp.asarray(yaw, jnp.float32)
    xz = jnp.asarray(root_xz, jnp.float32)
    pose = initial_pose(models, xz, yaw)
    gp = world_positions(models.skeleton, pose, cfg.root)
    if cfg.anchor == "simulated":
        rpos, ryaw = gp[cfg.root, jnp.array([0, 2])], facing_yaw(gp, cfg.pairs)
    else:
        rpos, ryaw = xz, yaw
    local = rotate_y(gp - jnp.stack([rpos[0], ground_under(models, rpos), rpos[1]]), -ryaw)
    k = lay.trajectory_samples // 2
    h = cfg.window.half_frames if cfg.window is not None else 0
    sim_state = None
    if cfg.use_dynamics:     # with lift_targets the simulator starts on the terrain (as realtime.HostLoop)
        sim_state = sim_init(models.sim, on_ground(models.sim, pose, models.terrain) if cfg.lift_targets else pose)
    return LoopState(
        key=key, frame=jnp.zeros((), jnp.int32), sim=sim_state, root_pos=rpos, root_yaw=ryaw,
        root_vel=jnp.zeros(3), positions=local, velocities=jnp.zeros((j, 3)), world_positions=gp,
        phase=jnp.zeros(lay.x_sizes()["phase_in"]), impulses=jnp.zeros((lay.num_colliders, 3)),
        future_pos=jnp.broadcast_to(rpos, (k, 2)), future_dir=jnp.broadcast_to(heading(ryaw), (k, 2)),
        hist_pos=jnp.broadcast_to(rpos, (cfg.history_frames, 2)),
        hist_yaw=jnp.broadcast_to(ryaw, (cfg.history_frames,)), hist_idx=jnp.zeros((), jnp.int32),
        sim_vel=jnp.zeros((h + 1, j, 3)), sim_idx=jnp.zeros((), jnp.int32),
        phase_params=jnp.zeros((lay.phase_channels, 3)), pushes=pushes, pull=pull)


_init_state_jit = jax.jit(_init_state)


# ------------------------------------------------------------------------------------------------ step
def trajectory_window(cfg: LoopConfig, state: LoopState, centre_pos: jax.Array, centre_yaw: jax.Array,
                      controls_t: Controls) -> tuple[jax.Array, jax.Array]:
    """World positions (S, 2) and unit directions (S, 2) of the trajectory window centred on frame i."""
    offs = cfg.sample_offsets
    half = cfg.layout.trajectory_samples // 2
    back = -offs[:half]                                               # frames back, >= 1
    slot = (state.hist_idx - jnp.asarray(back, jnp.int32)) % cfg.history_frames
    past_pos = state.hist_pos[slot]
    past_dir = heading(state.hist_yaw[slot])
    fut_pos, fut_dir = blend_trajectory(state.future_pos, state.future_dir, centre_pos, controls_t.velocity,
                                        controls_t.facing, cfg.trajectory_spacing_s, cfg.blend)
    pos = jnp.concatenate([past_pos, centre_pos[None], fut_pos])
    dirs = jnp.concatenate([past_dir, heading(centre_yaw)[None], fut_dir])
    return pos, dirs


def assemble_x(models: LoopModels, state: LoopState, controls_t: Controls) -> jax.Array:
    """x_i (d_x,) unnormalised, in ``MotionLayout`` order (module doc, steps 1-2)."""
    cfg = models.config
    lay = cfg.layout
    est_pos, est_yaw = advance_root(state.root_pos, state.root_yaw, state.root_vel, cfg.fps)
    pos, dirs = trajectory_window(cfg, state, est_pos, est_yaw, controls_t)
    tp = rotate_xz(pos - est_pos, -est_yaw)
    td = rotate_xz(dirs, -est_yaw)
    if models.terrain is None:
        terrain = jnp.zeros((3, lay.trajectory_samples))
    else:
        terrain = terrain_features(models.terrain, pos, dirs, height_at(models.terrain, est_pos)).T
    parts = {"phase_in": state.phase, "root_vel": state.root_vel, "positions": state.positions,
             "velocities": state.velocities, "traj_pos": tp, "traj_dir": td, "terrain": terrain,
             "impulses": state.impulses, "gait": controls_t.gait, "style": controls_t.style}
    return assemble(parts, lay.x_slices, batch_dims=0, xp=jnp)


def condition_inputs(cfg: LoopConfig, norm: dict, x: jax.Array) -> jax.Array:
    """The network input of x (..., d_x): (x - x_mean) / x_std with the checkpoint's statistics (masked columns,
    x_std = +inf, exactly 0), clipped to +-``cfg.input_clip`` standard deviations when set. The one input
    conditioning of every generator (the loop's kinematic module and PFNN's rollout)."""
    xn = (x - norm["x_mean"]) / norm["x_std"]
    if cfg.input_clip is not None:          # inputs far outside the training range (e.g. contact spikes)
        xn = jnp.clip(xn, -cfg.input_clip, cfg.input_clip)
    return xn


def target_pose(cfg: LoopConfig, y_parts: dict, root_pos: jax.Array, root_yaw: jax.Array,
                ancestors: tuple[int, ...] = (), ground: jax.Array | float = 0.0) -> Pose:
    """Target Pose (canonical world) from y's rot6d and positions in the root frame (root_pos (2,), root_yaw
    (), its origin at height ``ground``, m: ``ground_under``)."""
    j = cfg.layout.num_joints
    rot = R.sixd_to_quat(y_parts["rot6d"].reshape(j, 6))
    rot = rot.at[cfg.root].set(R.quat_mul(R.yaw_to_quat(root_yaw), rot[cfg.root]))
    if ancestors:
        rot = rot.at[np.asarray(ancestors)].set(jnp.array([1.0, 0.0, 0.0, 0.0], rot.dtype))
    p = rotate_y(y_parts["positions"].reshape(j, 3)[cfg.root], root_yaw)
    return Pose(jnp.stack([root_pos[0] + p[0], ground + p[1], root_pos[1] + p[2]]), rot)


class KinematicStage(NamedTuple):
    """What the first half of a frame hands to the simulator and to the second half (one character):
    key (the state's next key), x (d_x,), y (d_y,), parts of y by name, kin_pos (2,) / kin_yaw () the
    kinematic root frame of i, target (Pose, canonical world)."""

    key: jax.Array
    x: jax.Array
    y: jax.Array
    y_parts: dict
    kin_pos: jax.Array
    kin_yaw: jax.Array
    target: Pose


def kinematic_stage(models: LoopModels, state: LoopState, controls_t: Controls) -> KinematicStage:
    """Steps 1-4 of a frame (module doc): x_i -> kinematic module -> y_i -> target pose. Pure; no physics."""
    cfg = models.config
    lay = cfg.layout
    key, k_kin = jax.random.split(state.key)
    x = assemble_x(models, state, controls_t)
    norm = models.norm
    xn = condition_inputs(cfg, norm, x)
    gs = lay.gate_slice
    yn = kinematic_apply(models.kinematic, cfg.kinematic, xn[None], xn[None, gs], key=k_kin,
                         steps=cfg.kinematic_steps)[0]
    y = yn * norm["y_std"] + norm["y_mean"]
    yp = split(y, lay.y_slices)
    # target pose in the root frame of i (previous frame advanced by the predicted d_i)
    kin_pos, kin_yaw = advance_root(state.root_pos, state.root_yaw, yp["root_vel"], cfg.fps)
    anc = models.sim.meta.pose_map.ancestors if models.sim is not None else ()
    target = target_pose(cfg, yp, kin_pos, kin_yaw, anc, ground_under(models, kin_pos))
    return KinematicStage(key, x, y, yp, kin_pos, kin_yaw, target)


def root_frame_motion(cfg: LoopConfig, state: LoopState, world: jax.Array, root_pos: jax.Array,
                      root_yaw: jax.Array, ground: jax.Array | float = 0.0) -> tuple[jax.Array, jax.Array]:
    """Step 6's joint positions (J, 3) m and velocities (J, 3) m/s of world positions ``world`` (J, 3) in the
    root frame (root_pos (2,), root_yaw (), origin at height ``ground``: ``ground_under``): velocities are the
    backward difference against ``state.world_positions`` times fps."""
    origin = jnp.stack([root_pos[0], jnp.asarray(ground, world.dtype), root_pos[1]])
    return rotate_y(world - origin, -root_yaw), rotate_y((world - state.world_positions) * cfg.fps, -root_yaw)


def next_state(cfg: LoopConfig, state: LoopState, key: jax.Array, y_parts: dict, world: jax.Array,
               root_pos: jax.Array, root_yaw: jax.Array, positions: jax.Array, velocities: jax.Array,
               phase: jax.Array, **fields) -> LoopState:
    """Step 8: the state of the next frame from y_i's parts (d_i, predicted trajectory), the fed-back world
    positions ``world`` (J, 3), their root frame (root_pos (2,), root_yaw ()) and ``root_frame_motion``
    (positions, velocities (J, 3)), the phase p_i (2 C S); the predicted future trajectory (root frame of i)
    is mapped to world coordinates, the root frame pushed into the history ring buffer. ``fields``: other
    ``LoopState`` fields to set (simulator state, impulses, phase-module buffers); the rest are kept."""
    k = cfg.layout.trajectory_samples // 2
    fut_pos = root_pos + rotate_xz(y_parts["traj_pos"].reshape(k, 2), root_yaw)
    fut_dir = rotate_xz(y_parts["traj_dir"].reshape(k, 2), root_yaw)
    hist_pos, hidx = ring_write(state.hist_pos, state.hist_idx, root_pos)
    hist_yaw, _ = ring_write(state.hist_yaw, state.hist_idx, root_yaw)
    return state._replace(key=key, frame=state.frame + 1, root_pos=root_pos, root_yaw=root_yaw,
                          root_vel=y_parts["root_vel"], positions=positions, velocities=velocities,
                          world_positions=world, phase=phase, future_pos=fut_pos, future_dir=fut_dir,
                          hist_pos=hist_pos, hist_yaw=hist_yaw, hist_idx=hidx, **fields)


def feedback_stage(models: LoopModels, state: LoopState, ks: KinematicStage, fed: Pose, impulses: jax.Array,
                   failed: jax.Array, sim_state, *, simulated: bool) -> tuple[LoopState, StepOutputs]:
    """Steps 6-7 of a frame: the fed-back pose ``fed`` (the simulated pose, or the target without dynamics),
    its contact ``impulses`` (N_b, 3) N s in world axes and the simulator's ``failed`` flag -> phase p_i and
    the next state (``sim_state`` is stored as is). ``simulated`` (static): whether ``fed`` came from a
    simulator (False: it is ``ks.target``, one forward-kinematics pass serves both)."""
    cfg = models.config
    lay = cfg.layout
    j = lay.num_joints
    yp = ks.y_parts
    if simulated:                                             # one FK for both poses
        both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), ks.target, fed)
        target_gp, gp = world_positions(models.skeleton, both, cfg.root)
    else:
        target_gp = gp = world_positions(models.skeleton, ks.target, cfg.root)

    # root frame of the fed-back pose; its joint positions / velocities there
    if cfg.anchor == "simulated":
        rpos, ryaw = gp[cfg.root, jnp.array([0, 2])], facing_yaw(gp, cfg.pairs)
    elif cfg.anchor == "tracked":     # kinematic frame moved by how far the body is off its target
        xz = jnp.array([0, 2])
        k = cfg.anchor_gain
        rpos = ks.kin_pos + k * (gp[cfg.root, xz] - target_gp[cfg.root, xz])
        ryaw = wrap_angle(ks.kin_yaw + k * wrap_angle(facing_yaw(gp, cfg.pairs) - facing_yaw(target_gp, cfg.pairs)))
    else:
        rpos, ryaw = ks.kin_pos, ks.kin_yaw
    impulses = impulses_in_root_frame(impulses, ryaw)         # world axes -> this root frame (as the dataset)
    positions, velocities = root_frame_motion(cfg, state, gp, rpos, ryaw, ground_under(models, rpos))

    # phase p_i
    sim_vel, sim_idx, phase_params = state.sim_vel, state.sim_idx, state.phase_params
    if cfg.use_phase_module:
        sim_vel, sim_idx = ring_write(sim_vel, sim_idx, velocities)
        target_now = yp["velocities"].reshape(j, 3)
        window = inference_window(cfg.window, ring_ordered(sim_vel, sim_idx), target_now,
                                  future_targets(models, yp["phase_out"], target_now))
        wn = (window - models.pae_stats["mean"]) / models.pae_stats["input_std"]   # static columns -> 0
        pv = phase_variables(models.pae, cfg.pae, wn)
        phase = pv["input"]
        if cfg.phase_smoothing > 0.0:
            pem = jnp.stack([pv["a"], pv["f"], pv["s"][(cfg.pae.trajectory_samples - 1) // 2]], axis=-1)
            phase_params = smooth_phase(pem, state.phase_params, state.frame == 0, cfg.phase_smoothing, cfg.fps)
            phase = phase_from_params(phase_params, jnp.asarray(cfg.pae.sample_offsets(), jnp.float32))
        if cfg.phase_blend < 1.0:     # toward the kinematic module's own predicted phase (DeepPhase's update)
            phase = cfg.phase_blend * phase + (1.0 - cfg.phase_blend) * phase_from_prediction(cfg, yp["phase_out"])
    else:
        phase = phase_from_prediction(cfg, yp["phase_out"])

    d = yp["root_vel"]
    new = next_state(cfg, state, ks.key, yp, gp, rpos, ryaw, positions, velocities, phase, sim=sim_state,
                     impulses=impulses, sim_vel=sim_vel, sim_idx=sim_idx, phase_params=phase_params)
    out = StepOutputs(x=ks.x, y=ks.y, target=ks.target, sim_pose=fed, target_positions=target_gp, sim_positions=gp,
                      root_pos=rpos, root_yaw=ryaw, root_vel=d, phase=phase, impulses=impulses, failed=failed)
    return new, out


def ramp_target(models: LoopModels, state: LoopState, target: Pose) -> Pose:
    """The simulator's set point during the start ramp: ``target`` blended from the simulated pose with weight
    (frame + 1) / (ramp_frames + 1) while frame < ramp_frames (module doc, step 5), else ``target``."""
    n = models.config.ramp_frames
    if n == 0:
        return target
    current = qpos_to_pose(models.sim.meta.pose_map, state.sim.data.qpos)
    w = (state.frame + 1).astype(jnp.float32) / (n + 1)
    blended = blend_poses(current, target, w)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(state.frame < n, a, b), blended, target)


def pomp_step(models: LoopModels, state: LoopState, controls_t: Controls) -> tuple[LoopState, StepOutputs]:
    """One frame of the closed loop for ONE character (module doc). Pure; vmap / scan / jit it.
    ``kinematic_stage`` -> PD + MJX step (``sim.runner.MJXRunner``, behind stop_gradient, toward the conditioned
    target) -> ``feedback_stage``; ``pomp_jax.realtime`` runs the same two stages around C MuJoCo instead."""
    cfg = models.config
    ks = kinematic_stage(models, state, controls_t)
    if cfg.use_dynamics:
        runner = MJXRunner(models.sim, models.terrain,
                           SetPoint(cfg.lift_targets, cfg.track_velocity, cfg.interpolate_targets), cfg.faults)
        sim_state, o = runner.step_one(
            state.sim, ramp_target(models, state, ks.target), state.pushes, state.pull,
            root_scale=residual_scale(state.pushes, state.sim.frame, cfg.push_recover_frames,
                                      cfg.push_residual_scale))
        fed, impulses, failed = o.pose, o.impulses, o.failed
    else:
        sim_state, fed, o = None, ks.target, None
        impulses, failed = jnp.zeros((cfg.layout.num_colliders, 3)), jnp.zeros((), bool)
    new, out = feedback_stage(models, state, ks, fed, impulses, failed, sim_state, simulated=cfg.use_dynamics)
    return new, out._replace(wrench=None if o is None else o.wrench)


def rollout(models: LoopModels, init: LoopState, controls: Controls) -> tuple[LoopState, StepOutputs]:
    """``lax.scan`` of ``pomp_step`` over the frames of ``controls`` (leading axis F) for one character."""
    check_shape("controls.velocity", controls.velocity, (None, 2))
    return jax.lax.scan(lambda s, c: pomp_step(models, s, c), init, controls)


def batch_rollout(models: LoopModels, init: LoopState, controls: Controls) -> tuple[LoopState, StepOutputs]:
    """``rollout`` vmapped over characters: init and controls with a leading B axis (models shared)."""
    return jax.vmap(rollout, in_axes=(None, 0, 0))(models, init, controls)


rollout_jit = jax.jit(rollout)
batch_rollout_jit = jax.jit(batch_rollout)


def batch_init(models: LoopModels, keys: jax.Array, root_xz: jax.Array, yaw: jax.Array,
               pushes: Pushes | None = None, pull: Pull | None = None) -> LoopState:
    """``init_state`` for B characters: keys (B, 2), root_xz (B, 2), yaw (B,), optional batched
    pushes / pulls (leading B)."""
    return jax.vmap(lambda k, p, a, pu, pl: init_state(models, k, p, a, pushes=pu, pull=pl),
                    in_axes=(0, 0, 0, 0 if pushes is not None else None, 0 if pull is not None else None)
                    )(keys, jnp.asarray(root_xz, jnp.float32), jnp.asarray(yaw, jnp.float32), pushes, pull)

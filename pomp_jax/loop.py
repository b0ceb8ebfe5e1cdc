"""The POMP closed loop (paper section 3, Fig. 2a): kinematic module -> target pose -> PD + MJX step ->
phase of the simulated pose -> next motion variables, for any skeleton, one frame per ``pomp_step``.

One frame i (``pomp_step(models, state, controls_t) -> (state, outputs)``), with the state holding the
quantities of frame i-1:

1. **Root frame estimate** of frame i: the root frame of i-1 advanced by d_{i-1} (constant velocity). The
   trajectory window of x_i is expressed in it (training pairs hold frame i's window in frame i's root frame,
   which the loop cannot know before it predicts d_i; the difference is one frame of root acceleration).
2. **x_i** in ``MotionLayout`` order, assembled exactly as ``kinematic.data.clip_pairs`` does:
   p_{i-1} (phase of the simulated pose of i-1), d_{i-1}, q_{i-1}, qdot_{i-1} (fed-back pose of i-1 in the
   root frame of i-1), trajectory window of frame i (past samples from a ring buffer of past root frames,
   the centre, and the future samples blended from the previous prediction and the user's controls,
   ``controls.blend_trajectory``), terrain heights (``sim.terrain.terrain_features`` on 3 lines, minus the
   ground height under the character; zeros on flat ground and without a terrain), contact impulses of the
   last simulation step (the paper's j_{i}, produced by the step of frame i-1), gait and style one-hots
   from the controls. Normalised with the checkpoint's x statistics (then clipped to +-``input_clip``
   standard deviations when set).
3. **Kinematic module** (``kinematic_apply``, cfg.sample_steps DDIM steps, a fresh key per frame split
   from ``state.key``); y_i denormalised.
4. **Target pose**: 6D rotations -> quaternions (``rotations.sixd_to_quat``); the root joint's rotation is
   relative to the root frame (as in ``features.motion_features``), so its world rotation is
   yaw_to_quat(yaw_i) * q_root; joints above the root are identity; the root frame of i is the root frame
   of i-1 advanced by the predicted d_i = (v_x, v_z, yaw rate) in the frame of i-1; the root joint sits at
   the predicted root-frame position q_i[root] of that frame.
5. **Simulation** (``use_dynamics``): ``sim.faults.guarded_step`` (PD + MJX substeps, outputs behind
   ``stop_gradient``; a failed step is reset and flagged). Without dynamics the target pose is the
   fed-back pose and the impulses are zero. The simulator's set point is the target pose conditioned as
   ``realtime.HostLoop`` conditions it for C MuJoCo (all on by default): for the first ``ramp_seconds`` it
   is blended in from the simulated pose (weight (frame + 1) / (ramp frames + 1); root linearly, rotations
   by slerp), it is lifted out of the terrain (``lift_targets``; the characters also start with their lowest
   collider ``sim.clearance.GROUND_CLEARANCE`` above it), and the root residual damps toward its horizontal
   and rotational velocity (``track_velocity="root"``; finite difference of consecutive set points, the
   previous one held in ``SimState.prev_target``), and inside the frame the set point moves from the previous
   target to this one over the substeps (``interpolate_targets``). Around a push the residual root limits
   follow the push schedule (``push_residual_scale``, ``push_recover_s``). ``StepOutputs.target`` stays the
   kinematic module's pose.
6. **Root frame of i** for the fed-back pose: with ``anchor="simulated"`` (default) it is re-derived from
   the fed-back pose exactly as ``features.motion_features`` defines it (root joint projected on y = 0,
   facing = horizontal normal of the summed left-right hip/shoulder vectors; unsmoothed: a causal loop
   cannot use the data pipeline's centred Gaussian), so the kinematic root frame never drifts away from the
   simulated body; with ``anchor="kinematic"`` it is the root frame of step 4; with ``anchor="tracked"`` it is
   the root frame of step 4 moved by ``anchor_gain`` times the offset of the simulated pose from the target
   pose (root position, and facing measured the same unsmoothed way on both, so the gait's sway cancels).
   Re-basing on the body's facing every frame ("simulated") integrates that frame's facing error into the
   heading at the frame rate (``experiments/loop_options.py`` measures the anchors). Joint positions and
   velocities (backward difference of world positions times fps, as the data pipeline) in that frame.
7. **Phase** (``use_phase_module``): the aligned-PAE inference window of the simulated character
   (``phase.window.inference_window``): the last H + 1 simulated velocities (a ring buffer in the state),
   K artificial frames from the residual acceleration (faded out over them by default, ``mode="fade"``), and
   H - K predicted target frames i+K+1 .. i+H. The target frames come from the PAE decoder applied to the
   kinematic module's predicted phase parameters of the centre sample (``future_targets="decode"``, paper
   section 3.4: "reconstruct L_i and compute Q_i = D_p(L_i)"), or are the current target velocity held
   (``"hold"``). The window is normalised with the PAE's statistics (columns the PAE never saw move, and the
   joints above the root, to exactly 0: ``mask_static_window``) and ``phase_variables`` gives p_i (2 C S).
   With ``phase_smoothing`` > 0 (default 0.75) the centre window's per-channel (a, f, s) first pass a
   phase-locked filter (``smooth_phase``: the previous frame's shift advanced by its frequency, moved part of
   the way to the PEM's; state ``LoopState.phase_params``) and p_i is parameterised from the filtered values
   (``phase_from_params``). With ``phase_blend`` < 1 it is blended toward the predicted phase below.
   Without the phase module (``use_phase_module=False``) p_i is the kinematic module's own predicted phase
   output: the S_f = L/2 + 1 predicted samples (pe_x, pe_y) are used as they are for tau >= 0, and the past
   samples tau < 0 are extrapolated from the centre sample's (a, f, s): s(tau) = s - f tau,
   pe = (a cos 2 pi s, a sin 2 pi s) (the parameterisation ``phase_variables`` uses).
8. **Next state**: d_i (the prediction), the fed-back pose in its root frame, the predicted future
   trajectory of y_i (samples k = 1 .. L/2, root frame of i) mapped to world coordinates, the root frame of
   i pushed into the history ring buffer, the impulses.

Batching: ``rollout`` is ``lax.scan`` of ``pomp_step``; ``batch_rollout`` vmaps it over characters, each with
its own state (start position on a shared terrain, key, pushes / pulls) and controls. Jit at the edge
(``rollout_jit``, ``batch_rollout_jit``). ``LoopModels`` is a pytree whose static part is ``LoopConfig``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pomp_jax.controls import BlendConfig, Controls, blend_trajectory  # noqa: E402
from pomp_jax.errors import PompInputError, check_shape  # noqa: E402
from pomp_jax.kinematic.config import KinematicConfig  # noqa: E402
from pomp_jax.kinematic.model import kinematic_apply  # noqa: E402
from pomp_jax.motion import rotations as R  # noqa: E402
from pomp_jax.motion.layout import MotionLayout, assemble, split  # noqa: E402
from pomp_jax.motion.skeleton import forward_kinematics  # noqa: E402
from pomp_jax.motion.types import Skeleton  # noqa: E402
from pomp_jax.phase.pae import TWO_PI, PAEConfig, pae_decode, phase_encoding  # noqa: E402
from pomp_jax.phase.window import InferenceWindowConfig, inference_window, phase_variables, wrap_cycles  # noqa: E402
from pomp_jax.phase.window import STD_FLOOR as PAE_STD_FLOOR  # noqa: E402
from pomp_jax.sim.clearance import TRACK_VELOCITY, blend_poses, on_ground  # noqa: E402
from pomp_jax.sim.faults import FaultConfig, guarded_step  # noqa: E402
from pomp_jax.sim.contacts import impulses_in_root_frame  # noqa: E402
from pomp_jax.sim.perturb import Pull, Pushes, residual_scale  # noqa: E402
from pomp_jax.sim.pose import Pose, qpos_to_pose  # noqa: E402
from pomp_jax.sim.step import Sim, SimState, sim_init  # noqa: E402
from pomp_jax.sim.terrain import Terrain, height_at, terrain_features  # noqa: E402

if TYPE_CHECKING:
    from pomp_jax.sim.character import Character

_ANCHORS = ("tracked", "simulated", "kinematic")
_FUTURE = ("decode", "hold")


# ---------------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class LoopConfig:
    """Static configuration of the loop (hashable; the static half of ``LoopModels``).

    fps: animation frame rate (the simulator's, the PAE's and the dataset's). root: skeleton index of the
    root joint (the simulated root). pairs: (left, right) joint pairs whose summed difference defines the
    facing (``features.across_pairs``). trajectory_spacing_s: seconds between trajectory samples (1/6).
    use_dynamics / use_phase_module: ablation switches (module doc). future_targets: "decode" | "hold".
    anchor: "tracked" | "simulated" | "kinematic" (module doc, step 6). kinematic_steps: DDIM steps (None: the model
    config's sample_steps). Simulator set-point conditioning (module doc, step 5): lift_targets (start on
    and lift targets out of the terrain), track_velocity "root" | "all" | "none" (what the PD damps toward:
    the set point's velocity or rest), ramp_seconds (0: no start ramp),
    interpolate_targets (the set point moves from the previous frame's target over the substeps, as
    ``pomp simulate`` tracks the mocap). ``realtime.HostLoop`` reads the same four fields by default.
    Push schedule (both loops): from the first frame of a non-zero push until ``push_recover_s`` after its last
    the residual root limits are ``push_residual_scale`` times the simulator's (``perturb.residual_scale``; the
    perturbed training episodes' protocol: full bound until the bump, ``free_root_bound`` 0.3 of it after),
    so small pushes are absorbed and large ones knock the character down; 1.0 turns it off.
    phase_blend w in [0, 1]: with the phase module, p_i = w (PEM phase) + (1 - w) (the kinematic module's own
    predicted phase, as without the module); 1 (default): the PEM alone, as the paper (docs/phase.md measures
    0.5 and 0.75: better FMD and tracking, more foot skating).
    phase_smoothing beta in [0, 1): with the phase module, a phase-locked filter on the PEM's centre-window
    parameters (module doc, step 7): each channel's shift is advanced by its frequency over the frame and
    moved (1 - beta) of the way to the PEM's; amplitude and frequency are low-passed with the same gain.
    0: the PEM alone, as the paper; 0.75 (default, chosen on the val split and checked on train, docs/phase.md):
    the loop's phase then changes from frame to frame about as much as the training data's.
    """

    layout: MotionLayout
    kinematic: KinematicConfig
    fps: float
    root: int
    pairs: tuple[tuple[int, int], ...]
    pae: PAEConfig | None = None
    window: InferenceWindowConfig | None = None
    trajectory_spacing_s: float = 1.0 / 6.0
    use_dynamics: bool = True
    use_phase_module: bool = True
    future_targets: str = "decode"
    anchor: str = "kinematic"
    anchor_gain: float = 0.05
    blend: BlendConfig = BlendConfig()
    faults: FaultConfig = FaultConfig()
    kinematic_steps: int | None = None
    input_clip: float | None = 2.0
    lift_targets: bool = True
    track_velocity: str = "root"
    ramp_seconds: float = 0.5
    interpolate_targets: bool = True
    push_residual_scale: float = 0.3
    push_recover_s: float = 1.0
    phase_blend: float = 1.0
    phase_smoothing: float = 0.75

    def __post_init__(self) -> None:
        if self.anchor not in _ANCHORS:
            raise PompInputError(f"anchor={self.anchor!r}; expected one of {_ANCHORS}", field="anchor")
        if self.future_targets not in _FUTURE:
            raise PompInputError(f"future_targets={self.future_targets!r}; expected one of {_FUTURE}",
                                 field="future_targets")
        if self.input_clip is not None and not self.input_clip > 0:
            raise PompInputError(f"input_clip={self.input_clip}; expected > 0 (standard deviations) or None",
                                 field="input_clip")
        if not 0.0 <= self.anchor_gain <= 1.0:
            raise PompInputError(f"anchor_gain={self.anchor_gain}; expected in [0, 1]", field="anchor_gain")
        if not self.fps > 0:
            raise PompInputError(f"fps={self.fps}; expected > 0", field="fps")
        if self.track_velocity not in TRACK_VELOCITY:
            raise PompInputError(f"track_velocity={self.track_velocity!r}; expected one of {TRACK_VELOCITY}",
                                 field="track_velocity")
        if not 0.0 <= self.phase_blend <= 1.0:
            raise PompInputError(f"phase_blend={self.phase_blend}; expected in [0, 1]", field="phase_blend")
        if not 0.0 <= self.phase_smoothing < 1.0:
            raise PompInputError(f"phase_smoothing={self.phase_smoothing}; expected in [0, 1)",
                                 field="phase_smoothing")
        if not 0.0 <= self.push_residual_scale <= 1.0:
            raise PompInputError(f"push_residual_scale={self.push_residual_scale}; expected in [0, 1]",
                                 field="push_residual_scale")
        if not self.push_recover_s >= 0:
            raise PompInputError(f"push_recover_s={self.push_recover_s}; expected >= 0", field="push_recover_s")
        if not self.ramp_seconds >= 0:
            raise PompInputError(f"ramp_seconds={self.ramp_seconds}; expected >= 0", field="ramp_seconds")
        if self.sample_offsets[: self.layout.trajectory_samples // 2].max(initial=-1) >= 0:
            raise PompInputError("trajectory_spacing_s * fps rounds to 0 frames", field="trajectory_spacing_s")
        if self.use_phase_module and (self.pae is None or self.window is None):
            raise PompInputError("use_phase_module needs a PAE config and an inference-window config", field="pae")

    @property
    def sample_offsets(self) -> np.ndarray:
        """Frame offsets of the trajectory samples (S,), e.g. -60 .. 60 by 10 at 60 fps."""
        half = self.layout.trajectory_samples // 2
        return np.round(np.arange(-half, half + 1) * self.trajectory_spacing_s * self.fps).astype(np.int64)

    @property
    def push_recover_frames(self) -> int:
        """Frames after a push's end during which the push schedule still holds (``push_recover_s``)."""
        return int(round(self.push_recover_s * self.fps))

    @property
    def ramp_frames(self) -> int:
        """Frames of the start ramp (``ramp_seconds`` at ``fps``, rounded as ``realtime.HostLoop``)."""
        return int(round(self.ramp_seconds * self.fps))

    @property
    def history_frames(self) -> int:
        """Length of the root-frame history ring buffer: the farthest past sample, in frames."""
        return int(max(1, -self.sample_offsets.min()))


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False)
class LoopModels:
    """Everything the loop reads. Leaves: kinematic params, normalisation {x_mean, x_std, y_mean, y_std},
    PAE params and stats {mean, std} (or None), the Sim (or None), the terrain (or None), the skeleton
    (metres) and the rest pose (standing at the origin, facing +Z). Static: ``config``."""

    config: LoopConfig
    kinematic: dict
    norm: dict
    skeleton: Skeleton
    rest_pose: Pose
    pae: dict | None = None
    pae_stats: dict | None = None
    sim: Sim | None = None
    terrain: Terrain | None = None

    def tree_flatten(self):
        return ((self.kinematic, self.norm, self.skeleton, self.rest_pose, self.pae, self.pae_stats, self.sim,
                 self.terrain), self.config)

    @classmethod
    def tree_unflatten(cls, config, leaves):
        return cls(config, *leaves)


class LoopState(NamedTuple):
    """State of one character after frame i-1 (add a leading B under vmap). World = canonical (x, z).

    key: PRNG key; frame: () int32; sim: SimState or None; root_pos (2,) and root_yaw () the root frame of
    i-1; root_vel (3,) d_{i-1}; positions, velocities (J, 3) the fed-back pose of i-1 in its root frame;
    world_positions (J, 3) its world joint positions; phase (2 C S) p_{i-1}; impulses (N_b, 3) N s;
    future_pos, future_dir (L/2, 2) world predicted future trajectory; hist_pos (N_h, 2), hist_yaw (N_h,)
    ring buffer of past root frames, hist_idx its next write slot; sim_vel (H + 1, J, 3) ring buffer of
    fed-back root-frame velocities, sim_idx its next write slot; phase_params (C, 3) the phase module's
    centre-window (a, f Hz, s cycles) of i-1 after the filter (``phase_smoothing``; zeros before the first frame
    and while the filter is off); pushes / pull: this character's
    perturbations (or None).
    """

    key: jax.Array
    frame: jax.Array
    sim: SimState | None
    root_pos: jax.Array
    root_yaw: jax.Array
    root_vel: jax.Array
    positions: jax.Array
    velocities: jax.Array
    world_positions: jax.Array
    phase: jax.Array
    impulses: jax.Array
    future_pos: jax.Array
    future_dir: jax.Array
    hist_pos: jax.Array
    hist_yaw: jax.Array
    hist_idx: jax.Array
    sim_vel: jax.Array
    sim_idx: jax.Array
    phase_params: jax.Array
    pushes: Pushes | None = None
    pull: Pull | None = None


class StepOutputs(NamedTuple):
    """Per frame: x (d_x,) unnormalised input, y (d_y,) denormalised output; target / sim Pose (canonical
    world); target_positions / sim_positions (J, 3) world joint positions; root_pos (2,), root_yaw () the
    root frame of the fed-back pose; root_vel (3,) predicted d_i; phase (2 C S) p_i; impulses (N_b, 3);
    failed () bool (simulation reset this frame)."""

    x: jax.Array
    y: jax.Array
    target: Pose
    sim_pose: Pose
    target_positions: jax.Array
    sim_positions: jax.Array
    root_pos: jax.Array
    root_yaw: jax.Array
    root_vel: jax.Array
    phase: jax.Array
    impulses: jax.Array
    failed: jax.Array


# --------------------------------------------------------------------------------------------- building
def _rest_pose(skeleton: Skeleton, character=None) -> Pose:
    """Standing pose at the origin facing +Z: the character's reference pose, else the skeleton's rest
    pose (identity rotations) lifted so its lowest joint is at y = 0."""
    j = skeleton.num_joints
    if character is not None:
        return Pose(jnp.asarray(character.ref_root_pos, jnp.float32),
                    jnp.asarray(character.ref_rotations, jnp.float32))
    rot = np.tile(np.array([1.0, 0, 0, 0], np.float32), (j, 1))
    _, gp = forward_kinematics(skeleton, rot, np.asarray(skeleton.offsets, np.float32))
    gp = np.asarray(gp)
    root_pos = np.asarray(skeleton.offsets[0], np.float64) - np.array([0.0, gp[:, 1].min(), 0.0])
    return Pose(jnp.asarray(root_pos, jnp.float32), jnp.asarray(rot))


def default_pairs(skeleton: Skeleton, rest: Pose) -> tuple[tuple[int, int], ...]:
    """The facing pairs ``features.motion_features`` would choose, from the rest pose."""
    from pomp_jax.motion.features import across_pairs, left_right_pairs

    gp = np.asarray(_world_positions(skeleton, rest, _root_of(skeleton, None)))[None]
    pairs = across_pairs(skeleton, gp, left_right_pairs(list(skeleton.names)))
    return tuple((int(a), int(b)) for a, b in pairs)


def _root_of(skeleton: Skeleton, character) -> int:
    if character is not None:
        return int(character.root)
    return 0


def mask_static_inputs(norm: dict, layout: MotionLayout, skeleton: Skeleton, root: int, std_floor: float) -> dict:
    """Inputs that carry nothing the loop can reproduce are normalised to exactly 0 (x_std = +inf):

    - columns whose training std sits at the floor (constant in the training data: terrain heights of a
      dataset on flat ground, colliders that never touched, the trajectory's centre sample, one-hot labels of
      a single class); the network cannot have learned to use them, but a loop value off the training
      constant would be divided by the floor (1e-2) and arrive 100x amplified;
    - positions and velocities of joints ABOVE the root joint (static parents such as Bandai's
      ``joint_Root``): the data pipeline leaves them where the capture put them (a point on the floor the
      character walks away from), the loop carries them along with the root (identity rotations), so their
      root-frame values mean different things in training and in the loop.
    """
    cols = [layout.x_slices[key].start + 3 * a + k for key in ("positions", "velocities")
            for a in _ancestors(skeleton, root) for k in range(3)]
    return dict(norm, x_std=_static_to_inf(norm["x_std"], std_floor, cols))


def _static_to_inf(std, std_floor: float, columns: list[int]) -> np.ndarray:
    """A float32 copy of ``std`` with +inf where it sits at ``std_floor`` and at ``columns``."""
    out = np.array(std, np.float32)
    out[out <= std_floor * (1.0 + 1e-4)] = np.inf
    out[np.asarray(columns, np.int64)] = np.inf
    return out


def _ancestors(skeleton: Skeleton, root: int) -> list[int]:
    """Joints above ``root`` (its parent first)."""
    parents = np.asarray(skeleton.parents)
    anc, j = [], int(parents[root])
    while j >= 0:
        anc.append(j)
        j = int(parents[j])
    return anc


def mask_static_window(pae_stats: dict, skeleton: Skeleton, root: int,
                       std_floor: float = PAE_STD_FLOOR) -> dict:
    """The PAE's statistics with ``input_std`` (3J,): the std the inference window is normalised by, +inf
    (normalised to exactly 0, the training value) for the velocity columns the PAE never saw move:

    - columns whose training std sits at the floor (``phase.window.velocity_stats``' 1e-5);
    - the joints ABOVE the root joint (static parents such as Bandai's ``joint_Root``): static where the
      capture put them in the data, carried along with the root in the loop. Unmasked, such a joint's ~1.4 m/s
      arrived divided by the 1e-5 floor, ~10^5 standard deviations, and the phase of the simulated pose had
      about 40 % of the data's amplitude (docs/phase.md).

    ``std`` itself is kept for denormalising the PAE decoder's output (``_future_targets``)."""
    cols = [3 * a + k for a in _ancestors(skeleton, root) for k in range(3)]
    return dict(pae_stats, input_std=_static_to_inf(pae_stats["std"], std_floor, cols))


def make_models(kinematic_params: dict, kinematic_cfg: KinematicConfig, norm: dict, layout: MotionLayout, *,
                fps: float, skeleton: Skeleton | None = None, sim: Sim | None = None,
                pae_params: dict | None = None, pae_cfg: PAEConfig | None = None, pae_stats: dict | None = None,
                terrain: Terrain | None = None, use_dynamics: bool = True, use_phase_module: bool = True,
                window: InferenceWindowConfig | None = None, input_std_floor: float | None = 1e-2,
                character: Character | None = None, **config_fields) -> LoopModels:
    """Check that the parts agree and build ``LoopModels``.

    skeleton: metres; default the sim character's. sim: from ``sim.step.make_sim`` (required with
    ``use_dynamics``). norm: the kinematic checkpoint's normalisation. window: default
    ``InferenceWindowConfig(fps, pae_cfg.window_seconds, mode="fade")``. ``config_fields``: other
    ``LoopConfig`` fields (anchor, future_targets, blend, trajectory_spacing_s, root, pairs, kinematic_steps,
    faults, phase_blend).
    ``input_std_floor``: the checkpoint's std floor (``PairsConfig.std_floor``); see ``mask_static_inputs``
    (None: no masking). character: the ``sim.character.Character`` whose reference (standing) pose the
    characters start in when there is no sim (default: the skeleton's rest pose, which need not be a standing
    pose: Bandai's has the root on the floor); with a sim, the sim's character.
    """
    if sim is not None:
        character = sim.meta.character
    if skeleton is None:
        if character is None:
            raise PompInputError("give a skeleton or a sim", field="skeleton")
        skeleton = character.skeleton
    j = skeleton.num_joints
    if layout.num_joints != j:
        raise PompInputError(f"layout has {layout.num_joints} joints, the skeleton {j}", field="layout")
    if (kinematic_cfg.d_x, kinematic_cfg.d_y) != (layout.d_x, layout.d_y):
        raise PompInputError(f"kinematic config d_x, d_y = {kinematic_cfg.d_x}, {kinematic_cfg.d_y}; the layout "
                             f"needs {layout.d_x}, {layout.d_y}", field="kinematic_cfg")
    for k, n in (("x_mean", layout.d_x), ("x_std", layout.d_x), ("y_mean", layout.d_y), ("y_std", layout.d_y)):
        if k not in norm:
            raise PompInputError(f"normalisation has no {k!r}", field="norm")
        check_shape(f"norm[{k!r}]", np.asarray(norm[k]), (n,))
    if use_dynamics:
        if sim is None:
            raise PompInputError("use_dynamics=True needs a Sim (sim.step.make_sim)", field="sim")
        if abs(sim.meta.config.fps - fps) > 1e-6:
            raise PompInputError(f"sim runs at {sim.meta.config.fps} fps, the loop at {fps}", field="fps")
        if len(sim.meta.collider_geoms) != layout.num_colliders:
            raise PompInputError(f"character has {len(sim.meta.collider_geoms)} colliders, the layout "
                                 f"{layout.num_colliders}", field="layout")
        if sim.meta.character.skeleton.num_joints != j:
            raise PompInputError("sim character and skeleton disagree on the joint count", field="skeleton")
    if use_phase_module:
        if pae_params is None or pae_cfg is None or pae_stats is None:
            raise PompInputError("use_phase_module=True needs pae_params, pae_cfg and pae_stats", field="pae")
        if abs(pae_cfg.fps - fps) > 1e-6:
            raise PompInputError(f"PAE is for {pae_cfg.fps} fps, the loop runs at {fps}", field="fps")
        if (pae_cfg.latent_channels, pae_cfg.trajectory_samples) != (layout.phase_channels,
                                                                      layout.trajectory_samples):
            raise PompInputError("PAE channels / samples differ from the layout's phase_channels / "
                                 "trajectory_samples", field="pae_cfg")
        if int(pae_params["enc"]["conv1"]["w"].shape[1]) != 3 * j:
            raise PompInputError("PAE input channels are not 3 x joints", field="pae_params")
        for k in ("mean", "std"):
            check_shape(f"pae_stats[{k!r}]", np.asarray(pae_stats[k]), (3 * j,))
        if window is None:
            # "fade": the residual correction ramps out over the K artificial frames, so the window joins the
            # target frames without a step (docs/phase.md: on the val and train splits it scored a better FMD
            # and path error than "hold" at equal tracking success)
            window = InferenceWindowConfig(fps=fps, window_seconds=pae_cfg.window_seconds, mode="fade")
    if layout.trajectory_samples < 3:
        raise PompInputError("the loop needs at least 3 trajectory samples", field="layout")
    if character is not None and character.skeleton.num_joints != j:
        raise PompInputError("character and skeleton disagree on the joint count", field="character")
    rest = _rest_pose(skeleton, character)
    root = config_fields.pop("root", _root_of(skeleton, character))
    pairs = config_fields.pop("pairs", None)
    if pairs is None:
        pairs = default_pairs(skeleton, rest)
    if input_std_floor is not None:
        norm = mask_static_inputs(norm, layout, skeleton, int(root), input_std_floor)
    if pae_stats is not None:
        pae_stats = mask_static_window(pae_stats, skeleton, int(root))
    cfg = LoopConfig(layout=layout, kinematic=kinematic_cfg, fps=float(fps), root=int(root), pairs=tuple(pairs),
                     pae=pae_cfg, window=window, use_dynamics=use_dynamics, use_phase_module=use_phase_module,
                     **config_fields)
    f32 = lambda t: None if t is None else jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), t)  # noqa: E731
    return LoopModels(cfg, kinematic_params, f32(dict(norm)), skeleton, rest, pae_params,
                      f32(pae_stats), sim if use_dynamics else None, terrain)


def load_models(kinematic_path, pae_path=None, *, sim: Sim | None = None, terrain: Terrain | None = None,
                **kw) -> LoopModels:
    """``make_models`` from a ``pomp train`` checkpoint and (optionally) a ``pomp train-pae`` model file.

    Without a sim, give ``skeleton`` (the dataset's, metres) and ``fps`` (or a PAE file); the root joint
    defaults to the one the data pipeline used (``canonical.root_joint``: Hips, not a static parent such as
    Bandai's ``joint_Root``). Inputs the checkpoint was trained WITHOUT (``meta["pairs"]``: phase "zeros",
    impulses "zeros") are masked: their x_std is set to +inf, so they normalise to exactly 0, as in training,
    whatever the loop computes for them.
    """
    from pomp_jax.kinematic.train import load_model as load_kinematic

    params, kcfg, meta = load_kinematic(kinematic_path)
    if not isinstance(kcfg, KinematicConfig):
        raise PompInputError("the closed loop runs the POMP kinematic module, not PFNN "
                             "(pomp_jax.eval.evaluate has a kinematic PFNN rollout)", path=kinematic_path)
    pae = {}
    if pae_path is not None:
        from pomp_jax.phase.losses import load_model as load_pae

        p, c, s, _ = load_pae(pae_path)
        pae = dict(pae_params=p, pae_cfg=c, pae_stats=s)
        kw.setdefault("fps", c.fps)
    else:
        kw.setdefault("use_phase_module", False)
    if "fps" not in kw:
        if sim is None:
            raise PompInputError("give fps (no PAE model and no sim to read it from)", field="fps")
        kw["fps"] = sim.meta.config.fps
    if sim is None and "root" not in kw and kw.get("skeleton") is not None:
        from pomp_jax.motion.canonical import root_joint

        kw["root"] = root_joint(kw["skeleton"])
    norm, layout = dict(meta["normalisation"]), meta["layout"]
    pairs = meta.get("pairs", {})
    masked = [k for k, v in (("phase_in", pairs.get("phase")), ("impulses", pairs.get("impulses"))) if v == "zeros"]
    if masked:
        x_std = np.array(norm["x_std"], np.float32)
        for k in masked:
            x_std[layout.x_slices[k]] = np.inf
        norm["x_std"] = x_std
    kw.setdefault("input_std_floor", float(meta.get("pairs", {}).get("std_floor", 1e-2)))
    return make_models(params, kcfg, norm, layout, sim=sim, terrain=terrain, **pae, **kw)


# --------------------------------------------------------------------------------------------- geometry
def _rot2(v: jax.Array, yaw: jax.Array) -> jax.Array:
    """Rotate (x, z) vectors (..., 2) about +Y by yaw (the 2D form of ``features.rotate_y``)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, z = v[..., 0], v[..., 1]
    return jnp.stack([c * x + s * z, -s * x + c * z], axis=-1)


def _rot3(v: jax.Array, yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


def _heading(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.sin(yaw), jnp.cos(yaw)], axis=-1)


def _wrap(a: jax.Array) -> jax.Array:
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def advance_root(pos: jax.Array, yaw: jax.Array, d: jax.Array, fps: float) -> tuple[jax.Array, jax.Array]:
    """Root frame (pos (2,), yaw ()) advanced one frame by d = (v_x, v_z, yaw rate) in its own frame."""
    return pos + _rot2(d[:2], yaw) / fps, _wrap(yaw + d[2] / fps)


def _world_positions(skeleton: Skeleton, pose: Pose, root: int) -> jax.Array:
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


def _ring_write(buf: jax.Array, idx: jax.Array, value: jax.Array) -> tuple[jax.Array, jax.Array]:
    return buf.at[idx].set(value), (idx + 1) % buf.shape[0]


def _ring_ordered(buf: jax.Array, idx: jax.Array) -> jax.Array:
    """Oldest first (idx is the next write slot, i.e. the oldest entry)."""
    return jnp.roll(buf, -idx, axis=0)


# ----------------------------------------------------------------------------------------------- state
def init_state(models: LoopModels, key: jax.Array, root_xz=(0.0, 0.0), yaw=0.0, *,
               pushes: Pushes | None = None, pull: Pull | None = None) -> LoopState:
    """A character standing in its rest pose at canonical (x, z) = ``root_xz`` facing ``yaw`` (radians
    about +Y), at rest: zero velocities, phase and impulses, a stationary trajectory history. vmappable
    (e.g. ``jax.vmap(lambda k, p, a: init_state(models, k, p, a))``). Jitted, so the state's arrays are
    committed like the ones a jitted rollout returns (continuing from a returned state does not recompile)."""
    return _init_state_jit(models, key, jnp.asarray(root_xz, jnp.float32), jnp.asarray(yaw, jnp.float32),
                           pushes, pull)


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
        from pomp_jax.sim.pose import root_world_rotation
        root_world = root_world_rotation(pm, rot)
        rot = rot.at[np.asarray(pm.ancestors)].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
    own = facing_yaw(_world_positions(models.skeleton, Pose(rest.root_pos, rot.at[cfg.root].set(root_world)),
                                      cfg.root), cfg.pairs)
    yaw = yaw - own
    rot = rot.at[cfg.root].set(R.quat_mul(R.yaw_to_quat(yaw), root_world))
    # the root joint right above root_xz at its rest height (a reference pose taken from a clip keeps the
    # clip's horizontal position, which is not an offset to carry over)
    p0 = jnp.asarray(rest.root_pos, jnp.float32)
    return Pose(jnp.stack([xz[0], p0[1], xz[1]]), rot)


def _init_state(models: LoopModels, key: jax.Array, root_xz, yaw, pushes, pull) -> LoopState:
    cfg = models.config
    lay = cfg.layout
    j = lay.num_joints
    yaw = jnp.asarray(yaw, jnp.float32)
    xz = jnp.asarray(root_xz, jnp.float32)
    pose = initial_pose(models, xz, yaw)
    gp = _world_positions(models.skeleton, pose, cfg.root)
    if cfg.anchor == "simulated":
        rpos, ryaw = gp[cfg.root, jnp.array([0, 2])], facing_yaw(gp, cfg.pairs)
    else:
        rpos, ryaw = xz, yaw
    local = _rot3(gp - jnp.stack([rpos[0], 0.0, rpos[1]]), -ryaw)
    k = lay.trajectory_samples // 2
    h = cfg.window.half_frames if cfg.window is not None else 0
    sim_state = None
    if cfg.use_dynamics:     # with lift_targets the simulator starts on the terrain (as realtime.HostLoop)
        sim_state = sim_init(models.sim, on_ground(models.sim, pose, models.terrain) if cfg.lift_targets else pose)
    return LoopState(
        key=key, frame=jnp.zeros((), jnp.int32), sim=sim_state, root_pos=rpos, root_yaw=ryaw,
        root_vel=jnp.zeros(3), positions=local, velocities=jnp.zeros((j, 3)), world_positions=gp,
        phase=jnp.zeros(lay.x_sizes()["phase_in"]), impulses=jnp.zeros((lay.num_colliders, 3)),
        future_pos=jnp.broadcast_to(rpos, (k, 2)), future_dir=jnp.broadcast_to(_heading(ryaw), (k, 2)),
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
    past_dir = _heading(state.hist_yaw[slot])
    fut_pos, fut_dir = blend_trajectory(state.future_pos, state.future_dir, centre_pos, controls_t.velocity,
                                        controls_t.facing, cfg.trajectory_spacing_s, cfg.blend)
    pos = jnp.concatenate([past_pos, centre_pos[None], fut_pos])
    dirs = jnp.concatenate([past_dir, _heading(centre_yaw)[None], fut_dir])
    return pos, dirs


def assemble_x(models: LoopModels, state: LoopState, controls_t: Controls) -> jax.Array:
    """x_i (d_x,) unnormalised, in ``MotionLayout`` order (module doc, steps 1-2)."""
    cfg = models.config
    lay = cfg.layout
    est_pos, est_yaw = advance_root(state.root_pos, state.root_yaw, state.root_vel, cfg.fps)
    pos, dirs = trajectory_window(cfg, state, est_pos, est_yaw, controls_t)
    tp = _rot2(pos - est_pos, -est_yaw)
    td = _rot2(dirs, -est_yaw)
    if models.terrain is None:
        terrain = jnp.zeros((3, lay.trajectory_samples))
    else:
        terrain = terrain_features(models.terrain, pos, dirs, height_at(models.terrain, est_pos)).T
    parts = {"phase_in": state.phase, "root_vel": state.root_vel, "positions": state.positions,
             "velocities": state.velocities, "traj_pos": tp, "traj_dir": td, "terrain": terrain,
             "impulses": state.impulses, "gait": controls_t.gait, "style": controls_t.style}
    return assemble(parts, lay.x_slices, batch_dims=0, xp=jnp)


def target_pose(cfg: LoopConfig, y_parts: dict, root_pos: jax.Array, root_yaw: jax.Array,
                ancestors: tuple[int, ...] = ()) -> Pose:
    """Target Pose (canonical world) from y's rot6d and positions in the root frame (root_pos, root_yaw)."""
    j = cfg.layout.num_joints
    rot = R.sixd_to_quat(y_parts["rot6d"].reshape(j, 6))
    rot = rot.at[cfg.root].set(R.quat_mul(R.yaw_to_quat(root_yaw), rot[cfg.root]))
    if ancestors:
        rot = rot.at[np.asarray(ancestors)].set(jnp.array([1.0, 0.0, 0.0, 0.0], rot.dtype))
    p = _rot3(y_parts["positions"].reshape(j, 3)[cfg.root], root_yaw)
    return Pose(jnp.stack([root_pos[0] + p[0], p[1], root_pos[1] + p[2]]), rot)


def _phase_from_prediction(cfg: LoopConfig, phase_out: jax.Array) -> jax.Array:
    """p_i (2 C S) from y's own predicted phase variables (use_phase_module=False; module doc, step 7)."""
    lay = cfg.layout
    s_n, c = lay.trajectory_samples, lay.phase_channels
    fut = phase_out.reshape(lay.future_samples, c, 5)
    pe_x, pe_y, f, a = fut[0, :, 0], fut[0, :, 1], fut[0, :, 2], fut[0, :, 3]
    s0 = _safe_atan2(pe_y, pe_x) / TWO_PI
    half = s_n // 2
    tau = -jnp.arange(half, 0, -1, dtype=jnp.float32) * cfg.trajectory_spacing_s        # past samples, s
    s = s0[None] - f[None] * tau[:, None]                                              # (half, C)
    past = jnp.stack([a * jnp.cos(TWO_PI * s), a * jnp.sin(TWO_PI * s)], axis=-1)      # (half, C, 2)
    return jnp.concatenate([past, fut[:, :, :2]]).reshape(-1)


def phase_from_params(params: jax.Array, offsets: jax.Array) -> jax.Array:
    """p (2 C S) from the centre window's per-channel (a, f Hz, s cycles) (C, 3) at sample offsets (S,) s:
    s(tau) = s - f tau, pe = (a cos 2 pi s, a sin 2 pi s) (``phase.window.phase_variables``; the shift is not
    wrapped first, as the results were measured: the closed loop amplifies float rounding)."""
    a, f, s = params[:, 0], params[:, 1], params[:, 2]
    shifts = s[None] - f[None] * offsets[:, None]                                   # (S, C)
    return phase_encoding(jnp.broadcast_to(a, shifts.shape), shifts).reshape(-1)


def smooth_phase(pem: jax.Array, prev: jax.Array, first: jax.Array, beta: float, fps: float) -> jax.Array:
    """Phase-locked filter of the PEM's (a, f, s) (C, 3) (``phase_smoothing``): the previous frame's shift is
    advanced by its frequency over 1 / fps (the window one frame later has s - f / fps), then moved
    (1 - beta) of the wrapped way to the PEM's; a and f are low-passed with the same gain. ``first``: the
    PEM's parameters as they are (no previous frame)."""
    k = 1.0 - beta
    s_pred = prev[:, 2] - prev[:, 1] / fps
    s = wrap_cycles(s_pred + k * wrap_cycles(pem[:, 2] - s_pred))
    af = prev[:, :2] + k * (pem[:, :2] - prev[:, :2])
    out = jnp.concatenate([af, s[:, None]], axis=-1)
    return jnp.where(first, pem, out)


def _safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    ok = x * x + y * y > 1e-20
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def _future_targets(models: LoopModels, phase_out: jax.Array, target_now: jax.Array) -> jax.Array:
    """Target velocities (H, J, 3) of frames i+1 .. i+H for the inference window."""
    cfg = models.config
    h, j = cfg.window.half_frames, cfg.layout.num_joints
    if cfg.future_targets == "hold":
        return jnp.broadcast_to(target_now, (h, j, 3))
    c = cfg.layout.phase_channels
    fut = phase_out.reshape(cfg.layout.future_samples, c, 5)[0]                      # centre sample (C, 5)
    s = _safe_atan2(fut[:, 1], fut[:, 0]) / TWO_PI
    win = pae_decode(models.pae, cfg.pae, fut[None, :, 3], fut[None, :, 2], fut[None, :, 4], s[None])[0]
    ph = cfg.pae.half_frames
    rows = win[ph + 1: ph + 1 + h] * models.pae_stats["std"] + models.pae_stats["mean"]
    if rows.shape[0] < h:                                   # PAE window shorter than the inference window
        rows = jnp.concatenate([rows, jnp.broadcast_to(rows[-1:], (h - rows.shape[0],) + rows.shape[1:])])
    return rows.reshape(h, j, 3)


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
    xn = (x - norm["x_mean"]) / norm["x_std"]
    if cfg.input_clip is not None:          # inputs far outside the training range (e.g. contact spikes)
        xn = jnp.clip(xn, -cfg.input_clip, cfg.input_clip)
    gs = lay.gate_slice
    yn = kinematic_apply(models.kinematic, cfg.kinematic, xn[None], xn[None, gs], key=k_kin,
                         steps=cfg.kinematic_steps)[0]
    y = yn * norm["y_std"] + norm["y_mean"]
    yp = split(y, lay.y_slices)
    # target pose in the root frame of i (previous frame advanced by the predicted d_i)
    kin_pos, kin_yaw = advance_root(state.root_pos, state.root_yaw, yp["root_vel"], cfg.fps)
    anc = models.sim.meta.pose_map.ancestors if models.sim is not None else ()
    target = target_pose(cfg, yp, kin_pos, kin_yaw, anc)
    return KinematicStage(key, x, y, yp, kin_pos, kin_yaw, target)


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
        target_gp, gp = _world_positions(models.skeleton, both, cfg.root)
    else:
        target_gp = gp = _world_positions(models.skeleton, ks.target, cfg.root)

    # root frame of the fed-back pose; its joint positions / velocities there
    if cfg.anchor == "simulated":
        rpos, ryaw = gp[cfg.root, jnp.array([0, 2])], facing_yaw(gp, cfg.pairs)
    elif cfg.anchor == "tracked":     # kinematic frame moved by how far the body is off its target
        xz = jnp.array([0, 2])
        k = cfg.anchor_gain
        rpos = ks.kin_pos + k * (gp[cfg.root, xz] - target_gp[cfg.root, xz])
        ryaw = _wrap(ks.kin_yaw + k * _wrap(facing_yaw(gp, cfg.pairs) - facing_yaw(target_gp, cfg.pairs)))
    else:
        rpos, ryaw = ks.kin_pos, ks.kin_yaw
    origin = jnp.stack([rpos[0], 0.0, rpos[1]])
    impulses = impulses_in_root_frame(impulses, ryaw)         # world axes -> this root frame (as the dataset)
    positions = _rot3(gp - origin, -ryaw)
    velocities = _rot3((gp - state.world_positions) * cfg.fps, -ryaw)

    # phase p_i
    sim_vel, sim_idx, phase_params = state.sim_vel, state.sim_idx, state.phase_params
    if cfg.use_phase_module:
        sim_vel, sim_idx = _ring_write(sim_vel, sim_idx, velocities)
        target_now = yp["velocities"].reshape(j, 3)
        window = inference_window(cfg.window, _ring_ordered(sim_vel, sim_idx), target_now,
                                  _future_targets(models, yp["phase_out"], target_now))
        wn = (window - models.pae_stats["mean"]) / models.pae_stats["input_std"]   # static columns -> 0
        pv = phase_variables(models.pae, cfg.pae, wn)
        phase = pv["input"]
        if cfg.phase_smoothing > 0.0:
            pem = jnp.stack([pv["a"], pv["f"], pv["s"][(cfg.pae.trajectory_samples - 1) // 2]], axis=-1)
            phase_params = smooth_phase(pem, state.phase_params, state.frame == 0, cfg.phase_smoothing, cfg.fps)
            phase = phase_from_params(phase_params, jnp.asarray(cfg.pae.sample_offsets(), jnp.float32))
        if cfg.phase_blend < 1.0:     # toward the kinematic module's own predicted phase (DeepPhase's update)
            phase = cfg.phase_blend * phase + (1.0 - cfg.phase_blend) * _phase_from_prediction(cfg, yp["phase_out"])
    else:
        phase = _phase_from_prediction(cfg, yp["phase_out"])

    # next state
    d = yp["root_vel"]
    k = lay.trajectory_samples // 2
    fut_pos = rpos + _rot2(yp["traj_pos"].reshape(k, 2), ryaw)
    fut_dir = _rot2(yp["traj_dir"].reshape(k, 2), ryaw)
    hist_pos, hidx = _ring_write(state.hist_pos, state.hist_idx, rpos)
    hist_yaw, _ = _ring_write(state.hist_yaw, state.hist_idx, ryaw)
    new = state._replace(key=ks.key, frame=state.frame + 1, sim=sim_state, root_pos=rpos, root_yaw=ryaw,
                         root_vel=d, positions=positions, velocities=velocities, world_positions=gp,
                         phase=phase, impulses=impulses, future_pos=fut_pos, future_dir=fut_dir,
                         hist_pos=hist_pos, hist_yaw=hist_yaw, hist_idx=hidx, sim_vel=sim_vel, sim_idx=sim_idx,
                         phase_params=phase_params)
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
    ``kinematic_stage`` -> PD + MJX step (``guarded_step``, behind stop_gradient, toward the conditioned
    target) -> ``feedback_stage``; ``pomp_jax.realtime`` runs the same two stages around C MuJoCo instead."""
    cfg = models.config
    ks = kinematic_stage(models, state, controls_t)
    if cfg.use_dynamics:
        sim_state, fed, impulses, failed = guarded_step(
            models.sim, state.sim, ramp_target(models, state, ks.target), state.pushes, state.pull, cfg.faults,
            terrain=models.terrain, lift_targets=cfg.lift_targets, track_velocity=cfg.track_velocity,
            interpolate_targets=cfg.interpolate_targets,
            root_scale=residual_scale(state.pushes, state.sim.frame, cfg.push_recover_frames,
                                      cfg.push_residual_scale))
    else:
        sim_state, fed = None, ks.target
        impulses, failed = jnp.zeros((cfg.layout.num_colliders, 3)), jnp.zeros((), bool)
    return feedback_stage(models, state, ks, fed, impulses, failed, sim_state, simulated=cfg.use_dynamics)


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


__all__ = ["LoopConfig", "LoopModels", "LoopState", "StepOutputs", "make_models", "load_models", "init_state",
           "batch_init", "pomp_step", "ramp_target", "mask_static_inputs", "KinematicStage", "kinematic_stage", "feedback_stage", "initial_pose",
           "rollout", "batch_rollout", "rollout_jit", "batch_rollout_jit",
           "assemble_x", "target_pose", "trajectory_window", "advance_root", "facing_yaw", "default_pairs"]

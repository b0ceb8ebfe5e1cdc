"""The loop's configuration, models, state and per-frame outputs (static config + pytrees)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import numpy as np

from pomp_jax.controls import BlendConfig
from pomp_jax.errors import PompInputError
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.motion.layout import MotionLayout
from pomp_jax.motion.types import Skeleton
from pomp_jax.phase.pae import PAEConfig
from pomp_jax.phase.window import InferenceWindowConfig
from pomp_jax.sim.clearance import TRACK_VELOCITY
from pomp_jax.sim.faults import FaultConfig
from pomp_jax.sim.perturb import Pull, Pushes
from pomp_jax.sim.pose import Pose
from pomp_jax.sim.step import Sim, SimState
from pomp_jax.sim.terrain import Terrain
from pomp_jax.sim.wrench import Wrench

_ANCHORS = ("tracked", "simulated", "kinematic")
_FUTURE = ("decode", "hold")


# ---------------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class LoopConfig:
    """Static configuration of the loop (hashable; the static half of ``LoopModels``).

    fps: animation frame rate (the simulator's, the PAE's and the dataset's). root: skeleton index of the root
    joint. pairs: (left, right) joint pairs whose summed difference defines the facing. trajectory_spacing_s:
    seconds between trajectory samples. use_dynamics / use_phase_module: ablation switches. future_targets:
    "decode" | "hold"; anchor: "kinematic" | "simulated" | "tracked" (package doc, steps 6-7). kinematic_steps:
    DDIM steps (None: the model config's). input_clip: bound on normalised inputs (standard deviations).
    Simulator set point (step 5; ``realtime.HostLoop`` reads the same fields): lift_targets, track_velocity
    ("root" | "all" | "none": what the PD damps toward), ramp_seconds (start blend), interpolate_targets (the set
    point moves from the previous target over the substeps). Push schedule: from the first frame of a push until
    ``push_recover_s`` after its last, the residual root limits are ``push_residual_scale`` times the
    simulator's (``perturb.residual_scale``). phase_blend w in [0, 1]: p_i = w PEM + (1 - w) the predicted phase.
    phase_smoothing beta in [0, 1): the phase-locked filter's gain (0: the paper's PEM output as it is).
    Measured effects of each choice: docs/phase.md, docs/usage.md.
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
    failed () bool (simulation reset this frame); wrench: the external wrench on the root in each of the frame's
    physics steps (``sim.wrench.Wrench``, (K,) fields; None without dynamics)."""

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
    wrench: Wrench | None = None

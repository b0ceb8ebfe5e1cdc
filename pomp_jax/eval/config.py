"""What ``pomp eval`` runs (``EvalConfig``) and which checkpoint kinds run the closed loop."""

from __future__ import annotations

from dataclasses import dataclass

from pomp_jax.errors import PompInputError
from pomp_jax.kinematic.config import KINEMATIC_PHASES

MODELS_WITH_LOOP = ("pomp", "pomp-moe")
KINEMATIC_IMPULSES = ("mask", "zeros")


@dataclass(frozen=True)
class EvalConfig:
    """What ``pomp eval`` runs. frames: rollout length per character (clips shorter are masked after their
    end; None: the longest evaluated clip, capped at 600). characters: clips evaluated (None: all of the
    split). horizon_s: look-ahead of the controls (s). warmup_s: time excluded from the metrics at the start
    (s). terrain: a ``sim.terrain`` kind ("flat" = no terrain). repeats: timed rollouts for the runtime.
    substeps: simulator substeps per frame (None: the dataset's simulate stage's). style / content: force every
    character's style / content label (index into the dataset's vocabulary). physics: with use_dynamics,
    "mujoco" (``realtime.HostLoop``) or "mjx" (jitted scan). controller: with use_dynamics, "pd" (the PD with the
    closed loop's residual root force, ``dataset_sim.closed_loop_root_bound``) or "mpc" (``realtime_mpc.mpc_loop``:
    root bound 0, the characters one after another; physics "mujoco"). phase_smoothing: the loop's
    ``LoopConfig.phase_smoothing`` for POMP / POMP-MoE (None: the loop's default; 0: the paper's unfiltered phase
    encoding module). window_mode: the phase module's inference
    window (``phase.window.InferenceWindowConfig.mode``: "fade" or the paper's "hold"; None: the loop's).

    The rollout setting, the same for every generator (``eval.generators.rollout_setting`` records it):
    input_clip: the bound (standard deviations) on the normalised inputs of ``loop.condition_inputs``, for the
    loop and PFNN alike (None: no clip; the default is ``loop.LoopConfig.input_clip``'s). kinematic_impulses:
    what a rollout WITHOUT a simulator feeds a checkpoint trained on the replay's contact impulses: "mask"
    (normalised to exactly 0, the training mean, as inputs trained as zeros are) or "zeros" (zero impulses,
    normalised as they come). A checkpoint trained on zero impulses always has them masked; with a simulator
    the impulses are the simulator's. kinematic_phase: the phase a POMP rollout WITHOUT the dynamic module feeds
    back, "predicted" (y's own; default) or "module" (the phase encoding module on the kinematic output;
    ``loop.runs_phase_module``); with the dynamic module the module always runs unless ``use_phase_module`` is off."""

    split: str = "test"
    frames: int | None = None
    characters: int | None = None
    use_dynamics: bool = False
    use_phase_module: bool = True
    seed: int = 0
    horizon_s: float = 0.5
    warmup_s: float = 1.0
    terrain: str = "flat"
    terrain_seed: int = 0
    repeats: int = 1
    substeps: int | None = None
    stride_seconds: float = 0.25
    penetration_tolerance: float = 0.01
    floating_tolerance: float = 0.05
    style: int | None = None
    content: int | None = None
    physics: str = "mujoco"
    controller: str = "pd"
    phase_smoothing: float | None = None
    window_mode: str | None = None
    input_clip: float | None = 2.0
    kinematic_impulses: str = "mask"
    kinematic_phase: str = "predicted"

    def __post_init__(self) -> None:
        if self.frames is not None and self.frames < 2:
            raise PompInputError(f"frames={self.frames}; expected >= 2", field="frames")
        if self.characters is not None and self.characters < 1:
            raise PompInputError(f"characters={self.characters}; expected >= 1", field="characters")
        if self.physics not in ("mujoco", "mjx"):
            raise PompInputError(f"physics={self.physics!r}; expected 'mujoco' or 'mjx'", field="physics")
        if self.controller not in ("pd", "mpc"):
            raise PompInputError(f"controller={self.controller!r}; expected 'pd' or 'mpc'", field="controller")
        if self.controller == "mpc" and self.physics != "mujoco":
            raise PompInputError("controller 'mpc' runs on C MuJoCo (physics 'mujoco')", field="controller")
        if self.horizon_s < 0 or self.warmup_s < 0 or self.repeats < 1:
            raise PompInputError("horizon_s and warmup_s must be >= 0, repeats >= 1", field="horizon_s")
        if self.phase_smoothing is not None and not 0.0 <= self.phase_smoothing < 1.0:
            raise PompInputError(f"phase_smoothing={self.phase_smoothing}; expected in [0, 1)",
                                 field="phase_smoothing")
        if self.window_mode not in (None, "fade", "hold"):
            raise PompInputError(f"window_mode={self.window_mode!r}; expected 'fade', 'hold' or None",
                                 field="window_mode")
        if self.input_clip is not None and not self.input_clip > 0:
            raise PompInputError(f"input_clip={self.input_clip}; expected > 0 or None", field="input_clip")
        if self.kinematic_phase not in KINEMATIC_PHASES:
            raise PompInputError(f"kinematic_phase={self.kinematic_phase!r}; expected one of {KINEMATIC_PHASES}",
                                 field="kinematic_phase")
        if self.kinematic_impulses not in KINEMATIC_IMPULSES:
            raise PompInputError(f"kinematic_impulses={self.kinematic_impulses!r}; expected one of "
                                 f"{KINEMATIC_IMPULSES}", field="kinematic_impulses")


__all__ = ["EvalConfig", "MODELS_WITH_LOOP", "KINEMATIC_IMPULSES"]

"""What ``pomp eval`` runs (``EvalConfig``) and which checkpoint kinds run the closed loop."""

from __future__ import annotations

from dataclasses import dataclass

from pomp_jax.errors import PompInputError

MODELS_WITH_LOOP = ("pomp", "pomp-moe")


@dataclass(frozen=True)
class EvalConfig:
    """What ``pomp eval`` runs. frames: rollout length per character (clips shorter are masked after their
    end; None: the longest evaluated clip, capped at 600). characters: clips evaluated (None: all of the
    split). horizon_s: look-ahead of the controls (s). warmup_s: time excluded from the metrics at the start
    (s). terrain: a ``sim.terrain`` kind ("flat" = no terrain). repeats: timed rollouts for the runtime.
    substeps: simulator substeps per frame (None: the dataset's simulate stage's). style: force every
    character's style label. physics: with use_dynamics, "mujoco" (``realtime.HostLoop``) or "mjx" (jitted
    scan). phase_smoothing: the loop's ``LoopConfig.phase_smoothing`` for POMP / POMP-MoE (None: the loop's
    default; 0: the paper's unfiltered phase encoding module)."""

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
    physics: str = "mujoco"
    phase_smoothing: float | None = None

    def __post_init__(self) -> None:
        if self.frames is not None and self.frames < 2:
            raise PompInputError(f"frames={self.frames}; expected >= 2", field="frames")
        if self.characters is not None and self.characters < 1:
            raise PompInputError(f"characters={self.characters}; expected >= 1", field="characters")
        if self.physics not in ("mujoco", "mjx"):
            raise PompInputError(f"physics={self.physics!r}; expected 'mujoco' or 'mjx'", field="physics")
        if self.horizon_s < 0 or self.warmup_s < 0 or self.repeats < 1:
            raise PompInputError("horizon_s and warmup_s must be >= 0, repeats >= 1", field="horizon_s")
        if self.phase_smoothing is not None and not 0.0 <= self.phase_smoothing < 1.0:
            raise PompInputError(f"phase_smoothing={self.phase_smoothing}; expected in [0, 1)",
                                 field="phase_smoothing")


__all__ = ["EvalConfig", "MODELS_WITH_LOOP"]

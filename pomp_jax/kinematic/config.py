"""Configuration of the kinematic module (encoder, diffusion decoder) and of the PFNN baseline.

Frozen dataclasses: hashable, so they can be static arguments of ``jax.jit``. Every size is explicit; nothing
here knows the skeleton, the joint count or the frame rate. See ``docs/kinematic.md`` for where each default
comes from (paper section 3.2 / 4.1, or a documented choice where the paper is silent).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from pomp_jax.errors import PompInputError

# Sizes of the paper's CMU layout (section 3.1/3.2, N_j = 31, N_b = 15, L = 12, C = 5); see docs/kinematic.md.
PAPER_D_X = 544
PAPER_D_Y = 388
PAPER_D_GATE = 130

_VARIANCES = ("analytic", "fixed")
_LAMBDAS = ("ddpm", "ddim")
_ENCODERS = ("ortho", "moe")
ORTHO_FORMS = ("cosine", "raw")


NOISE_PARTS = ("root_vel", "positions", "velocities")   # the x parts ``input_noise`` perturbs
# the phase a rollout without the dynamic module feeds back (``loop.runs_phase_module``): y's own predicted phase
# or the phase encoding module run on the kinematic output
KINEMATIC_PHASES = ("predicted", "module")


@dataclass(frozen=True)
class KinematicConfig:
    """Kinematic module: gating net E_g, (Ortho-)MoE encoder E_m, diffusion decoder over 8 motion codes.

    d_x: motion-variable size (encoder input), d_y: output size, d_gate: gating input size (p_{i-1}).
    gate_slice: optional (start, stop) of the gating input inside x, used when a batch has no "gate_in".
    """

    d_x: int
    d_y: int
    d_gate: int
    gate_slice: tuple[int, int] | None = None
    # encoder
    encoder_kind: str = "ortho"          # "ortho" (POMP) or "moe" (MANN/NSM weight blending, "POMP-MoE")
    n_experts: int = 8
    gate_hidden: tuple[int, ...] = (64, 64)
    expert_hidden: int = 1024            # hidden width of each expert branch (3 dense layers in all)
    d_w: int = 1024                      # principal component / phase motion embedding size
    dropout: float = 0.3
    ortho_weight: float = 0.1            # weight of the orthogonality penalty on the w_k
    ortho_form: str = "raw"              # "raw": mean <w_i, w_j>^2 (the paper's <w_i, w_j> = 0 as written);
                                         # "cosine": mean cos^2(w_i, w_j) (an ablation, docs/kinematic.md)
    # training only: Gaussian noise (std, normalised units) on the x-side pose (root velocity, joint positions and
    # velocities) against the exposure bias of autoregressive rollouts (docs/kinematic.md); 0 = the paper's
    input_noise: float = 0.0
    noise_slices: tuple[tuple[int, int], ...] = ()   # the (start, stop) columns of x it is added to
    # diffusion
    n_diffusion: int = 1000              # N forward steps
    beta_start: float = 1e-4             # linear beta schedule (DDPM / DDIM / Analytic-DPM "LS")
    beta_end: float = 0.02
    sample_steps: int = 5                # dim(tau) at inference
    train_steps: int = 5                 # dim(tau) of the chain unrolled in training
    variance: str = "analytic"           # "analytic" (Analytic-DPM) or "fixed" (sigma^2 = lambda^2)
    lambda_kind: str = "ddpm"            # lambda_n^2 = beta_tilde_n ("ddpm") or 0 ("ddim")
    diffusion_weight: float = 1.0        # weight of the denoising (self-consistency) term
    # denoiser eps_theta(z, n, w): MLP + Conv1d + LayerNorm + SiLU
    den_hidden: int = 224
    den_blocks: int = 2
    den_kernel: int = 3
    time_dim: int = 128

    def __post_init__(self) -> None:
        for name in ("d_x", "d_y", "d_gate", "n_experts", "expert_hidden", "d_w", "n_diffusion",
                     "sample_steps", "train_steps", "den_hidden", "den_blocks", "den_kernel", "time_dim"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PompInputError(f"{name}={v!r}; expected a positive int", field=name)
        if self.encoder_kind not in _ENCODERS:
            raise PompInputError(f"encoder_kind={self.encoder_kind!r}; expected one of {_ENCODERS}",
                                 field="encoder_kind")
        if self.ortho_form not in ORTHO_FORMS:
            raise PompInputError(f"ortho_form={self.ortho_form!r}; expected one of {ORTHO_FORMS}", field="ortho_form")
        if not self.diffusion_weight >= 0.0:
            raise PompInputError(f"diffusion_weight={self.diffusion_weight}; expected >= 0", field="diffusion_weight")
        if self.variance not in _VARIANCES:
            raise PompInputError(f"variance={self.variance!r}; expected one of {_VARIANCES}", field="variance")
        if self.lambda_kind not in _LAMBDAS:
            raise PompInputError(f"lambda_kind={self.lambda_kind!r}; expected one of {_LAMBDAS}",
                                 field="lambda_kind")
        if not 0.0 <= self.input_noise <= 1.0:
            raise PompInputError(f"input_noise={self.input_noise}; expected 0 <= std <= 1", field="input_noise")
        if self.input_noise > 0 and not self.noise_slices:
            raise PompInputError("input_noise > 0 needs noise_slices (KinematicConfig.from_layout fills them)",
                                 field="noise_slices")
        if any(not 0 <= a < b <= self.d_x for a, b in self.noise_slices):
            raise PompInputError(f"noise_slices={self.noise_slices}; expected ranges inside d_x={self.d_x}",
                                 field="noise_slices")
        if not 0.0 <= self.dropout < 1.0:
            raise PompInputError(f"dropout={self.dropout}; expected 0 <= rate < 1", field="dropout")
        if not 0.0 < self.beta_start < self.beta_end < 1.0:
            raise PompInputError("need 0 < beta_start < beta_end < 1", field="beta_start")
        if max(self.sample_steps, self.train_steps) > self.n_diffusion:
            raise PompInputError("sample_steps/train_steps must not exceed n_diffusion", field="sample_steps")
        if self.den_kernel % 2 != 1:
            raise PompInputError(f"den_kernel={self.den_kernel}; expected an odd kernel", field="den_kernel")
        if self.gate_slice is not None:
            a, b = self.gate_slice
            if not (0 <= a < b <= self.d_x and b - a == self.d_gate):
                raise PompInputError(f"gate_slice={self.gate_slice} does not select d_gate={self.d_gate} "
                                     f"columns of x (d_x={self.d_x})", field="gate_slice")

    def with_(self, **changes) -> "KinematicConfig":
        return replace(self, **changes)

    @classmethod
    def from_layout(cls, layout, preset: str = "paper", **changes) -> "KinematicConfig":
        """Sizes and gating slice from a ``pomp_jax.motion.layout.MotionLayout`` (anything with d_x, d_y and a
        gate_slice ``slice``); ``preset`` "paper", "medium" or "small"."""
        sl = layout.gate_slice
        kw = dict(d_x=int(layout.d_x), d_y=int(layout.d_y), d_gate=int(sl.stop - sl.start),
                  gate_slice=(int(sl.start), int(sl.stop)))
        parts = getattr(layout, "x_slices", {})
        kw["noise_slices"] = tuple((int(parts[k].start), int(parts[k].stop))
                                   for k in NOISE_PARTS if k in parts)
        kw.update(changes)
        if preset == "paper":
            return cls.paper(**kw)
        if preset == "medium":
            return cls.medium(**kw)
        if preset == "small":
            return cls.small(**kw)
        raise PompInputError(f"preset={preset!r}; expected 'paper', 'medium' or 'small'", field="preset")

    @classmethod
    def paper(cls, d_x: int = PAPER_D_X, d_y: int = PAPER_D_Y, d_gate: int = PAPER_D_GATE,
              **changes) -> "KinematicConfig":
        """Paper sizes: 8 experts x 3 layers x 1024, N = 1000, 5 DDIM steps; ~22.45M params for the CMU layout."""
        return cls(d_x=d_x, d_y=d_y, d_gate=d_gate, **changes)

    @classmethod
    def medium(cls, d_x: int, d_y: int, d_gate: int, **changes) -> "KinematicConfig":
        """The paper's structure with its widths x 3/8 (experts and motion codes 384, denoiser 96, time 48):
        about 3.9 M parameters on the Bandai-2 layout (22 joints), trainable on a CPU (issue 22)."""
        base = dict(expert_hidden=384, d_w=384, den_hidden=96, time_dim=48)
        base.update(changes)
        return cls(d_x=d_x, d_y=d_y, d_gate=d_gate, **base)

    @classmethod
    def small(cls, d_x: int, d_y: int, d_gate: int, **changes) -> "KinematicConfig":
        """A CPU-sized model for tests and quick experiments (same structure, narrow layers)."""
        base = dict(gate_hidden=(32,), expert_hidden=64, d_w=64, den_hidden=64, den_blocks=1, time_dim=32)
        base.update(changes)
        return cls(d_x=d_x, d_y=d_y, d_gate=d_gate, **base)


@dataclass(frozen=True)
class PFNNConfig:
    """Phase-functioned neural network (Holden et al. 2017): 3 layers, 4 control weight sets, Catmull-Rom.

    dropout is the DROP rate; PFNN's published "dropout 0.7" is a keep probability, so the drop rate is 0.3.
    """

    d_x: int
    d_y: int
    hidden: int = 512
    n_control: int = 4
    dropout: float = 0.3

    def __post_init__(self) -> None:
        for name in ("d_x", "d_y", "hidden"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PompInputError(f"{name}={v!r}; expected a positive int", field=name)
        if self.n_control < 4:
            raise PompInputError(f"n_control={self.n_control}; a cubic Catmull-Rom needs >= 4", field="n_control")
        if not 0.0 <= self.dropout < 1.0:
            raise PompInputError(f"dropout={self.dropout}; expected 0 <= rate < 1", field="dropout")

    @classmethod
    def paper(cls, d_x: int = PAPER_D_X, d_y: int = PAPER_D_Y, **changes) -> "PFNNConfig":
        return cls(d_x=d_x, d_y=d_y, **changes)

    @classmethod
    def medium(cls, d_x: int, d_y: int, **changes) -> "PFNNConfig":
        """The published width x 3/8 (192), as the kinematic module's ``medium``."""
        base = dict(hidden=192)
        base.update(changes)
        return cls(d_x=d_x, d_y=d_y, **base)

    @classmethod
    def small(cls, d_x: int, d_y: int, **changes) -> "PFNNConfig":
        base = dict(hidden=32)
        base.update(changes)
        return cls(d_x=d_x, d_y=d_y, **base)

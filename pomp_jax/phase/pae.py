"""Periodic autoencoder (PAE) of the phase encoding module (POMP section 3.4, eq. 6; DeepPhase design).

Shapes: a window is (B, T, D) joint velocities, T = 2 * round(window_seconds * fps / 2) + 1 frames centred
on the current frame (121 at 60 fps for 2 s), D = 3 * N_j features (joint-major, then x, y, z). Latent
channels C (5 in the paper).

Encoder: conv1d(D -> D_mid) -> layer norm over time -> ELU -> conv1d(D_mid -> C) = latent L (B, T, C).
FFT layer (``pomp_jax.phase.fft``) -> frequency f, amplitude a, offset b, each (B, C); a per-channel linear
layer (T -> 2) gives (x, y) and the phase shift s = atan2(y, x) / (2 pi) in (-1/2, 1/2] cycles.
Parameterised latent: a sin(2 pi (f t - s)) + b over the window times t (seconds, 0 at the centre frame).
Decoder (the "deconvolution" of the paper; a mirrored 1D convolution stack, as DeepPhase):
conv1d(C -> D_mid) -> layer norm over time -> ELU -> conv1d(D_mid -> D).
Phase encoding per channel: (a cos 2 pi s, a sin 2 pi s) -> (B, C, 2), flattened channel-major to (B, 2C).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from pomp_jax import nn
from pomp_jax.errors import check_shape
from pomp_jax.motion.rotations import TWO_PI
from pomp_jax.phase.fft import fft_parameters

Params = dict


@dataclass(frozen=True)
class PAEConfig:
    """PAE hyper-parameters. ``fps`` is required (never assumed).

    intermediate_channels: None -> max(1, input_channels // 3) (DeepPhase). kernel_size: None -> T, the
    whole window (DeepPhase); otherwise an odd number of frames. trajectory_samples: L + 1 = 13 points at
    which phase variables are read off (every window_seconds / L seconds across the window).
    """

    fps: float
    window_seconds: float = 2.0
    latent_channels: int = 5
    intermediate_channels: int | None = None
    kernel_size: int | None = None
    trajectory_samples: int = 13

    def __post_init__(self) -> None:
        if not self.fps > 0 or not self.window_seconds > 0:
            raise ValueError(f"fps and window_seconds must be > 0, got {self.fps}, {self.window_seconds}")
        if self.latent_channels < 1 or self.trajectory_samples < 3 or self.trajectory_samples % 2 == 0:
            raise ValueError("latent_channels must be >= 1 and trajectory_samples odd and >= 3 "
                             f"(L + 1 with L even), got {self.latent_channels}, {self.trajectory_samples}")
        if self.kernel_size is not None and (self.kernel_size < 1 or self.kernel_size % 2 == 0):
            raise ValueError(f"kernel_size must be a positive odd number, got {self.kernel_size}")

    @property
    def half_frames(self) -> int:
        """Frames on each side of the centre frame: round(window_seconds * fps / 2)."""
        return int(round(self.window_seconds * self.fps / 2.0))

    @property
    def num_frames(self) -> int:
        """T = 2 * half_frames + 1 (always odd so the window has a centre frame; 121 at 60 fps, 2 s)."""
        return 2 * self.half_frames + 1

    @property
    def kernel(self) -> int:
        return self.num_frames if self.kernel_size is None else self.kernel_size

    def mid_channels(self, input_channels: int) -> int:
        if self.intermediate_channels is not None:
            return self.intermediate_channels
        return max(1, input_channels // 3)

    def times(self) -> jax.Array:
        """Window times in seconds, 0 at the centre frame, 1/fps apart: (T,)."""
        h = self.half_frames
        return jnp.arange(-h, h + 1, dtype=jnp.float32) / self.fps

    def sample_offsets(self) -> jax.Array:
        """Offsets (s) of the trajectory samples across the window: (trajectory_samples,), e.g. -1 .. 1 by 1/6."""
        half = self.half_frames / self.fps
        return jnp.linspace(-half, half, self.trajectory_samples, dtype=jnp.float32)

    @classmethod
    def paper(cls, fps: float = 60.0) -> "PAEConfig":
        """Paper / DeepPhase sizes: 2 s window, C = 5, D_mid = D // 3, kernel = whole window."""
        return cls(fps=fps)

    @classmethod
    def small(cls, fps: float = 60.0) -> "PAEConfig":
        """Cheap variant for tests and CPU experiments: same window, C = 5, kernel of 0.25 s (odd frames)."""
        k = 2 * int(round(0.125 * fps)) + 1
        return cls(fps=fps, kernel_size=k, intermediate_channels=None)


def _conv_block_shapes(cfg: PAEConfig, c_in: int, c_mid: int, c_out: int) -> dict:
    """Weight shapes and uniform bounds of one conv block (the bounds of ``nn.conv1d_init``)."""
    k = cfg.kernel
    return {"conv1": ((k, c_in, c_mid), math.sqrt(1.0 / (c_in * k))),
            "conv2": ((k, c_mid, c_out), math.sqrt(1.0 / (c_mid * k)))}


def _conv_block(p: Params, x: jax.Array) -> jax.Array:
    """(B, T, c_in) -> (B, T, c_out). Layer norm over time per channel with per-frame affine (DeepPhase)."""
    y = nn.conv1d(p["conv1"], x)
    y = jnp.swapaxes(nn.layer_norm(p["norm1"], jnp.swapaxes(y, -1, -2)), -1, -2)
    y = nn.elu(y)
    return nn.conv1d(p["conv2"], y)


def pae_init(key: jax.Array, cfg: PAEConfig, input_channels: int) -> Params:
    """Parameters for windows of (T, input_channels). input_channels = 3 * N_j. (Jitted: one compile.)"""
    if input_channels < 1:
        raise ValueError(f"input_channels must be >= 1, got {input_channels}")
    return _pae_init_jit(key, cfg, int(input_channels))


def _pae_init(key: jax.Array, cfg: PAEConfig, input_channels: int) -> Params:
    # All weights come from ONE uniform draw, sliced: XLA on CPU compiles each separate random draw slowly
    # (nine draws took 38 s to compile on a loaded 2-core machine, one draw under 2 s). The distributions
    # are those of nn.conv1d_init / nn.dense_init: U(-sqrt(1/fan_in), +sqrt(1/fan_in)), zero biases.
    C, T, mid = cfg.latent_channels, cfg.num_frames, cfg.mid_channels(input_channels)
    spec = [("enc", _conv_block_shapes(cfg, input_channels, mid, C)),
            ("phase", {"w": ((C, T, 2), math.sqrt(1.0 / T))}),
            ("dec", _conv_block_shapes(cfg, C, mid, input_channels))]
    sizes = [math.prod(shape) for _, d in spec for shape, _ in d.values()]
    u = jax.random.uniform(key, (sum(sizes),), minval=-1.0, maxval=1.0)
    weights: dict = {}
    start = 0
    for block, d in spec:
        for name, (shape, bound) in d.items():
            n = math.prod(shape)
            weights[block, name] = bound * u[start:start + n].reshape(shape)
            start += n

    def conv(block: str, name: str) -> Params:
        w = weights[block, name]
        return {"w": w, "b": jnp.zeros((w.shape[-1],))}

    return {
        "enc": {"conv1": conv("enc", "conv1"), "norm1": nn.layer_norm_init(T), "conv2": conv("enc", "conv2")},
        "phase": {"w": weights["phase", "w"], "b": jnp.zeros((C, 2))},      # per-channel linear T -> 2
        "dec": {"conv1": conv("dec", "conv1"), "norm1": nn.layer_norm_init(T), "conv2": conv("dec", "conv2")},
    }


_pae_init_jit = jax.jit(_pae_init, static_argnums=(1, 2))


def input_channels_of(params: Params) -> int:
    return int(params["enc"]["conv1"]["w"].shape[1])


def _as_batch(params: Params, cfg: PAEConfig, x: jax.Array, name: str = "x") -> tuple[jax.Array, bool]:
    x = jnp.asarray(x)
    D = input_channels_of(params)
    if x.ndim == 2:
        check_shape(name, x, (cfg.num_frames, D))
        return x[None], True
    check_shape(name, x, (None, cfg.num_frames, D))
    return x, False


def phase_shift(params: Params, latent: jax.Array) -> jax.Array:
    """Per-channel linear layer (T -> 2) and atan2: latent (B, T, C) -> s (B, C) in cycles, (-1/2, 1/2]."""
    v = jnp.einsum("btc,ctk->bck", latent, params["phase"]["w"]) + params["phase"]["b"]
    x, y = v[..., 0], v[..., 1]
    # atan2's gradient is 0/0 at the origin (e.g. an all-zero latent at initialisation): give 0 there.
    ok = x * x + y * y > 1e-20
    s = jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0))
    return jnp.where(ok, s, 0.0) / TWO_PI


def parameterised_latent(cfg: PAEConfig, a: jax.Array, f: jax.Array, b: jax.Array, s: jax.Array,
                         times: jax.Array | None = None) -> jax.Array:
    """a sin(2 pi (f t - s)) + b: parameters (B, C) -> (B, T, C) over ``times`` (default the window times)."""
    t = cfg.times() if times is None else times
    return a[..., None, :] * jnp.sin(TWO_PI * (f[..., None, :] * t[:, None] - s[..., None, :])) + b[..., None, :]


def phase_encoding(a: jax.Array, s: jax.Array) -> jax.Array:
    """(a cos 2 pi s, a sin 2 pi s): (..., C) -> (..., C, 2)."""
    return jnp.stack([a * jnp.cos(TWO_PI * s), a * jnp.sin(TWO_PI * s)], axis=-1)


def pae_encode(params: Params, cfg: PAEConfig, x: jax.Array) -> dict[str, jax.Array]:
    """x: (B, T, D) -> dict(latent (B, T, C), a, f, b, s (B, C)). f in Hz, s in cycles."""
    xb, single = _as_batch(params, cfg, x)
    latent = _conv_block(params["enc"], xb)
    f, a, b = fft_parameters(latent, cfg.fps)
    s = phase_shift(params, latent)
    out = {"latent": latent, "a": a, "f": f, "b": b, "s": s}
    return {k: v[0] for k, v in out.items()} if single else out


def pae_decode(params: Params, cfg: PAEConfig, a: jax.Array, f: jax.Array, b: jax.Array,
               s: jax.Array) -> jax.Array:
    """Phase parameters (B, C) each -> reconstructed window (B, T, D) (for predicted phase parameters too)."""
    return _conv_block(params["dec"], parameterised_latent(cfg, a, f, b, s))


def pae_apply(params: Params, cfg: PAEConfig, x: jax.Array) -> dict[str, jax.Array]:
    """x: (B, T, D) (or (T, D)) -> dict(reconstruction (B, T, D), latent (B, T, C), signal (B, T, C)
    parameterised latent, a, f, b, s (B, C), phase_encoding (B, 2C) channel-major (x0, y0, x1, y1, ...))."""
    xb, single = _as_batch(params, cfg, x)
    enc = pae_encode(params, cfg, xb)
    signal = parameterised_latent(cfg, enc["a"], enc["f"], enc["b"], enc["s"])
    recon = _conv_block(params["dec"], signal)
    pe = phase_encoding(enc["a"], enc["s"]).reshape(xb.shape[0], -1)
    out = dict(enc, reconstruction=recon, signal=signal, phase_encoding=pe)
    return {k: v[0] for k, v in out.items()} if single else out


__all__ = ["PAEConfig", "pae_init", "pae_apply", "pae_encode", "pae_decode", "phase_shift",
           "parameterised_latent", "phase_encoding", "input_channels_of"]

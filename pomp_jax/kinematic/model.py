"""The kinematic module: phase-gated (Ortho-)MoE encoder + diffusion decoder over K motion codes.

    w, alpha = E(x, p_{i-1})                         encoder (moe.py), w (B, d_w), alpha (B, K)
    z0 = D(w, z_N), z_N ~ N(0, I)                    DDIM / Analytic-DPM reverse on tau (diffusion.py)
    y  = sum_k alpha_k z0_k                          (B, d_y)

Parameters: {"encoder": ..., "denoiser": ..., "state": {"gamma": (N+1,)}}. ``state`` is not trained: its
gradient is zero (stop_gradient) and ``trainable_mask`` marks it for ``optax.masked``; refresh it with
``kinematic_estimate_gamma`` (Monte-Carlo estimate over training data).

Training loss (``kinematic_loss``), see docs/kinematic.md:
    rec     = MSE(sum_k alpha_k z0_k, y)    z0 from the same reverse chain as inference (train_steps steps),
                                            reparameterised noise, gradients through every step (paper eq. 5)
    denoise = MSE(D_theta(z_n, n, w), sg(z0)),  n ~ U{1..N}, z_n ~ q(z_n | sg(z0))  (denoising score matching
                                            on the codes the model itself produces; makes eps_theta a noise
                                            predictor of the forward process at every n, as Gamma needs)
    ortho   = mean_{b, i<j} <w_i, w_j>^2      (Ortho-MoE only; cfg.ortho_form "cosine": cos^2(w_i, w_j))
    loss    = rec + diffusion_weight * denoise + ortho_weight * ortho
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import nn
from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.kinematic import diffusion
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.kinematic.denoiser import denoiser_apply, denoiser_init
from pomp_jax.kinematic.moe import encoder_apply, encoder_init, ortho_penalty

Params = dict


def kinematic_init(key: jax.Array, cfg: KinematicConfig, d_x: int | None = None, d_y: int | None = None,
                   d_gate: int | None = None) -> Params:
    """Initialise all parameters. d_x / d_y / d_gate, when given, must match ``cfg``."""
    for name, v in (("d_x", d_x), ("d_y", d_y), ("d_gate", d_gate)):
        if v is not None and v != getattr(cfg, name):
            raise PompInputError(f"{name}={v} but cfg.{name}={getattr(cfg, name)}", field=name)
    ke, kd = jax.random.split(key)
    return {"encoder": encoder_init(ke, cfg), "denoiser": denoiser_init(kd, cfg),
            "state": {"gamma": diffusion.initial_gamma(cfg)}}


def trainable_mask(params: Params) -> dict:
    """Pytree of bools, False for the non-trained ``state`` (use with optax.masked / to zero its updates)."""
    return {k: jax.tree_util.tree_map(lambda _: k != "state", v) for k, v in params.items()}


def count_params(params: Params) -> int:
    """Trainable parameter count (the Gamma table in ``state`` is excluded)."""
    return nn.count_params({k: v for k, v in params.items() if k != "state"})


def _x0_fn(params: Params, cfg: KinematicConfig, w: jax.Array):
    return lambda z, n: denoiser_apply(params["denoiser"], cfg, z, n, w)


def _gate_input(cfg: KinematicConfig, batch: dict) -> jax.Array:
    if "gate_in" in batch:
        return batch["gate_in"]
    if cfg.gate_slice is None:
        raise PompInputError("batch has no 'gate_in' and cfg.gate_slice is None", field="gate_in")
    a, b = cfg.gate_slice
    return batch["x"][:, a:b]


def kinematic_codes(params: Params, cfg: KinematicConfig, x: jax.Array, gate_in: jax.Array, *,
                    key: jax.Array, train: bool = False, steps: int | None = None):
    """Sample the motion codes. -> (z0 (B, K, d_y), alpha (B, K), w (B, d_w), w_k (B, K, d_w) or None)."""
    check_shape("x", x, (None, cfg.d_x))
    check_shape("gate_in", gate_in, (x.shape[0], cfg.d_gate))
    steps = cfg.sample_steps if steps is None else steps
    k_enc, k_zt, k_chain = jax.random.split(key, 3)
    w, alpha, w_k = encoder_apply(params["encoder"], cfg, x, gate_in, key=k_enc if train else None, train=train)
    z_T = jax.random.normal(k_zt, (x.shape[0], cfg.n_experts, cfg.d_y), w.dtype)
    gamma = jax.lax.stop_gradient(params["state"]["gamma"])
    z0 = diffusion.sample(_x0_fn(params, cfg, w), cfg, z_T, k_chain, gamma, steps=steps)
    return z0, alpha, w, w_k


def kinematic_apply(params: Params, cfg: KinematicConfig, x: jax.Array, gate_in: jax.Array, *,
                    key: jax.Array, train: bool = False, steps: int | None = None) -> jax.Array:
    """One frame: x (B, d_x), gate_in (B, d_gate) -> y (B, d_y). ``steps`` overrides cfg.sample_steps (1 or 5
    for the latency measurement). Deterministic given ``key``; jit with cfg, train, steps static."""
    z0, alpha, _, _ = kinematic_codes(params, cfg, x, gate_in, key=key, train=train, steps=steps)
    return jnp.einsum("bk,bkd->bd", alpha, z0)


def _noise_mask(cfg: KinematicConfig, dtype) -> jax.Array:
    """(d_x,) 1 on the columns ``cfg.input_noise`` perturbs (``cfg.noise_slices``), else 0."""
    m = np.zeros(cfg.d_x, np.float32)
    for a, b in cfg.noise_slices:
        m[a:b] = 1.0
    return jnp.asarray(m, dtype)


def kinematic_loss(params: Params, cfg: KinematicConfig, batch: dict, key: jax.Array):
    """batch {"x": (B, d_x), "y": (B, d_y), "gate_in": (B, d_gate) (or cfg.gate_slice)} -> (loss, aux)."""
    x, y = batch["x"], batch["y"]
    gate_in = _gate_input(cfg, batch)
    check_shape("y", y, (x.shape[0], cfg.d_y))
    k_codes, k_n, k_eps = jax.random.split(key, 3)
    if cfg.input_noise > 0:
        noise = jax.random.normal(jax.random.fold_in(key, 7), x.shape, x.dtype)
        x = x + cfg.input_noise * _noise_mask(cfg, x.dtype) * noise
    z0, alpha, w, w_k = kinematic_codes(params, cfg, x, gate_in, key=k_codes, train=True,
                                        steps=cfg.train_steps)
    y_hat = jnp.einsum("bk,bkd->bd", alpha, z0)
    rec = jnp.mean((y_hat - y) ** 2)

    target = jax.lax.stop_gradient(z0)
    b = x.shape[0]
    n = jax.random.randint(k_n, (b,), 1, cfg.n_diffusion + 1)
    z_n = diffusion.q_sample(diffusion.abar_table(cfg)[n], target,
                             jax.random.normal(k_eps, target.shape, target.dtype))
    den = jnp.mean((denoiser_apply(params["denoiser"], cfg, z_n, n, w) - target) ** 2)

    ortho = ortho_penalty(w_k, cfg.ortho_form)
    loss = rec + cfg.diffusion_weight * den + cfg.ortho_weight * ortho
    return loss, {"rec": rec, "denoise": den, "ortho": ortho, "alpha_max": jnp.mean(jnp.max(alpha, -1))}


def kinematic_estimate_gamma(params: Params, cfg: KinematicConfig, x: jax.Array, gate_in: jax.Array,
                             key: jax.Array, step_counts: tuple[int, ...] | None = None,
                             with_estimates: bool = False):
    """Return params with state.gamma re-estimated by Monte Carlo over the data (x, gate_in) (Analytic-DPM).

    The code samples z0 are the model's own codes for x (sample_steps chain); Gamma_n = E||eps_theta||^2/d is
    estimated at every timestep the step counts use (default {1, sample_steps, train_steps}) and linearly
    interpolated in between. Use a few thousand frames; jit with cfg, step_counts, with_estimates static.
    With ``with_estimates`` returns (params, (points (P,), raw estimates (P,))) (raw: before clipping to 1).
    """
    step_counts = tuple(sorted({1, cfg.sample_steps, cfg.train_steps})) if step_counts is None else step_counts
    k_codes, k_mc = jax.random.split(key)
    z0, _, w, _ = kinematic_codes(params, cfg, x, gate_in, key=k_codes)
    points = diffusion.gamma_points(cfg, step_counts)
    values = diffusion.estimate_gamma_at(_x0_fn(params, cfg, w), cfg, jax.lax.stop_gradient(z0), k_mc, points)
    new = dict(params)
    new["state"] = {"gamma": diffusion.gamma_table(cfg, points, values)}
    return (new, (jnp.asarray(points), values)) if with_estimates else new


def make_loss_fn(cfg: KinematicConfig):
    """``loss_fn(params, batch, key) -> (loss, aux)`` for ``pomp_jax.training.fit``."""
    return lambda params, batch, key: kinematic_loss(params, cfg, batch, key)


def make_eval_fn(cfg: KinematicConfig, seed: int = 0, steps: int | None = None):
    """``eval_fn(params, batch) -> MSE(y_hat, y)`` of the inference sampler with a fixed key (validation)."""
    def eval_fn(params: Params, batch: dict) -> jax.Array:
        y_hat = kinematic_apply(params, cfg, batch["x"], _gate_input(cfg, batch), key=jax.random.PRNGKey(seed),
                                steps=steps)
        return jnp.mean((y_hat - batch["y"]) ** 2)
    return eval_fn

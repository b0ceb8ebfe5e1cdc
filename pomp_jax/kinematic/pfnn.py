"""PFNN baseline (Holden et al. 2017): a 3-layer phase-functioned network.

Each layer's weights are a cyclic cubic Catmull-Rom spline of the scalar phase phi in [0, 2 pi) through
n_control (4) control weight sets placed at phases 2 pi c / n_control. Hidden width 512, ELU, dropout on each
layer's input (PFNN's "0.7" is its keep probability: drop rate 0.3).

The phase is an INPUT (B,) in radians; the caller derives it (PFNN: from foot contacts, 0 at left-foot
contact, pi at right-foot contact, linear in between; here also possible: the angle of the dominant PAE
channel's phase). Values outside [0, 2 pi) are wrapped.

Because a dense layer is linear in its weights, x @ W(phi) = sum_c w_c(phi) (x @ W_c) with the spline weights
w_c(phi); the network is evaluated that way (no per-sample weight matrices).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pomp_jax import nn
from pomp_jax.errors import check_shape
from pomp_jax.kinematic.config import PFNNConfig
from pomp_jax.kinematic.moe import blended_apply, experts_init
from pomp_jax.motion.rotations import TWO_PI

Params = dict


def catmull_rom_weights(phase: jax.Array, n_control: int) -> jax.Array:
    """Cyclic Catmull-Rom blending weights of the control sets: phase (B,) radians -> (B, n_control).

    With p = n phase / 2 pi, k1 = floor(p) mod n, t = p - floor(p) and neighbours k0 = k1-1, k2 = k1+1,
    k3 = k1+2 (mod n): W = c0 y_k0 + c1 y_k1 + c2 y_k2 + c3 y_k3, the cubic Hermite spline with tangents
    (y_k2 - y_k0)/2. The weights sum to one; at t = 0 they select y_k1 exactly.
    """
    p = jnp.mod(phase, TWO_PI) * (n_control / TWO_PI)
    base = jnp.floor(p)
    t = (p - base)[:, None]
    k1 = base.astype(jnp.int32) % n_control
    t2, t3 = t * t, t * t * t
    coef = jnp.concatenate([-0.5 * t + t2 - 0.5 * t3,
                            1.0 - 2.5 * t2 + 1.5 * t3,
                            0.5 * t + 2.0 * t2 - 1.5 * t3,
                            -0.5 * t2 + 0.5 * t3], axis=-1)                 # (B, 4)
    idx = (k1[:, None] + jnp.arange(-1, 3)[None, :]) % n_control            # (B, 4)
    return jnp.einsum("bj,bjc->bc", coef, jax.nn.one_hot(idx, n_control, dtype=coef.dtype))


def pfnn_init(key: jax.Array, cfg: PFNNConfig) -> Params:
    """Control weight sets: 3 layers d_x -> hidden -> hidden -> d_y, each w (n_control, d_in, d_out)."""
    return {"net": experts_init(key, cfg.n_control, [cfg.d_x, cfg.hidden, cfg.hidden, cfg.d_y])}


def pfnn_apply(params: Params, cfg: PFNNConfig, x: jax.Array, phase: jax.Array, *,
               key: jax.Array | None = None, train: bool = False) -> jax.Array:
    """x (B, d_x), phase (B,) radians -> y (B, d_y)."""
    check_shape("x", x, (None, cfg.d_x))
    check_shape("phase", phase, (x.shape[0],))
    coef = catmull_rom_weights(phase, cfg.n_control)
    return blended_apply(params["net"], x, coef, key=key, dropout=cfg.dropout, train=train)


def pfnn_loss(params: Params, cfg: PFNNConfig, batch: dict, key: jax.Array):
    """batch {"x": (B, d_x), "y": (B, d_y), "phase": (B,)} -> (MSE loss, aux)."""
    check_shape("y", batch["y"], (batch["x"].shape[0], cfg.d_y))
    y_hat = pfnn_apply(params, cfg, batch["x"], batch["phase"], key=key, train=True)
    mse = jnp.mean((y_hat - batch["y"]) ** 2)
    return mse, {"rec": mse}


def count_params(params: Params) -> int:
    return nn.count_params(params)

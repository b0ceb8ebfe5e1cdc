"""Phase-gated encoders: gating network E_g, Ortho-MoE E_m (POMP) and the standard MoE (MANN/NSM).

Shapes: x (B, d_x), gate_in (B, d_gate) -> alpha (B, K) (softmax, sums to one), w (B, d_w).
Expert parameters are stacked along a leading K axis: layer["w"] (K, d_in, d_out), layer["b"] (K, d_out).

* Ortho-MoE: K expert MLP branches run on x; branch k gives the principal component w_k (B, K, d_w); the
  embedding is w = sum_k alpha_k w_k. The orthogonality penalty acts on the w_k.
* Standard MoE (MANN / NSM): the K weight sets are blended with alpha (W = sum_k alpha_k W_k, b likewise) and
  ONE network is applied. Because a dense layer is linear in its weights, x @ (sum_k a_k W_k) equals
  sum_k a_k (x @ W_k); the implementation uses the right-hand side (no per-sample (d_in, d_out) matrices).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from pomp_jax import nn
from pomp_jax.errors import check_shape
from pomp_jax.kinematic.config import KinematicConfig

Params = dict


# ----------------------------------------------------------------------------------------------- gating
def gating_init(key: jax.Array, d_gate: int, hidden: tuple[int, ...], n_experts: int) -> Params:
    """Gating MLP d_gate -> hidden... -> n_experts."""
    return nn.mlp_init(key, [d_gate, *hidden, n_experts])


def gating_apply(params: Params, gate_in: jax.Array, *, key: jax.Array | None = None,
                 dropout: float = 0.0, train: bool = False) -> jax.Array:
    """gate_in (B, d_gate) -> blending coefficients alpha (B, K), softmax over K (ELU hidden layers)."""
    logits = nn.mlp(params, gate_in, activation=nn.elu, key=key, dropout_rate=dropout, train=train)
    return jax.nn.softmax(logits, axis=-1)


# ------------------------------------------------------------------------------------- stacked experts
def experts_init(key: jax.Array, n_experts: int, sizes: list[int]) -> Params:
    """K independent MLPs with layer sizes ``sizes``; each layer w (K, d_in, d_out), b (K, d_out)."""
    layers = []
    for k, (a, b) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        bound = math.sqrt(1.0 / a)
        w = jax.random.uniform(k, (n_experts, a, b), minval=-bound, maxval=bound)
        layers.append({"w": w, "b": jnp.zeros((n_experts, b))})
    return {"layers": layers}


def _layer_keys(key: jax.Array | None, n: int) -> list:
    return [None] * n if key is None else list(jax.random.split(key, n))


def experts_apply(params: Params, x: jax.Array, *, key: jax.Array | None = None, dropout: float = 0.0,
                  train: bool = False) -> jax.Array:
    """Ortho-MoE branches: x (B, d_in) -> per-expert outputs (B, K, d_out). ELU between layers, dropout
    on each layer's input (the same mask for every branch, as the branches read the same features)."""
    layers = params["layers"]
    h = None
    for i, (layer, k) in enumerate(zip(layers, _layer_keys(key, len(layers)))):
        if i == 0:
            h = jnp.einsum("bi,kio->bko", nn.dropout(k, x, dropout, train=train), layer["w"]) + layer["b"]
        else:
            h = jnp.einsum("bki,kio->bko", nn.dropout(k, h, dropout, train=train), layer["w"]) + layer["b"]
        if i < len(layers) - 1:
            h = nn.elu(h)
    return h


def blended_apply(params: Params, x: jax.Array, alpha: jax.Array, *, key: jax.Array | None = None,
                  dropout: float = 0.0, train: bool = False) -> jax.Array:
    """Standard MoE: apply the network whose weights are sum_k alpha_k W_k. x (B, d_in) -> (B, d_out)."""
    layers = params["layers"]
    h = x
    for i, (layer, k) in enumerate(zip(layers, _layer_keys(key, len(layers)))):
        h = nn.dropout(k, h, dropout, train=train)
        per_k = jnp.einsum("bi,kio->bko", h, layer["w"])           # x @ W_k for every k
        h = jnp.einsum("bk,bko->bo", alpha, per_k) + alpha @ layer["b"]
        if i < len(layers) - 1:
            h = nn.elu(h)
    return h


# ------------------------------------------------------------------------------------------ encoder
def encoder_init(key: jax.Array, cfg: KinematicConfig) -> Params:
    """Gating network + 3-layer expert stack d_x -> expert_hidden -> expert_hidden -> d_w."""
    kg, ke = jax.random.split(key)
    sizes = [cfg.d_x, cfg.expert_hidden, cfg.expert_hidden, cfg.d_w]
    return {"gate": gating_init(kg, cfg.d_gate, cfg.gate_hidden, cfg.n_experts),
            "experts": experts_init(ke, cfg.n_experts, sizes)}


def encoder_apply(params: Params, cfg: KinematicConfig, x: jax.Array, gate_in: jax.Array, *,
                  key: jax.Array | None = None, train: bool = False):
    """x (B, d_x), gate_in (B, d_gate) -> (w (B, d_w), alpha (B, K), w_k (B, K, d_w) or None for "moe")."""
    check_shape("x", x, (None, cfg.d_x))
    check_shape("gate_in", gate_in, (x.shape[0], cfg.d_gate))
    kg, ke = (None, None) if key is None else jax.random.split(key)
    alpha = gating_apply(params["gate"], gate_in, key=kg, dropout=cfg.dropout, train=train)
    if cfg.encoder_kind == "ortho":
        w_k = experts_apply(params["experts"], x, key=ke, dropout=cfg.dropout, train=train)
        w = jnp.einsum("bk,bkd->bd", alpha, w_k)
        return w, alpha, w_k
    w = blended_apply(params["experts"], x, alpha, key=ke, dropout=cfg.dropout, train=train)
    return w, alpha, None


def pairwise_cosine_sq(w_k: jax.Array, eps: float = 1e-6) -> jax.Array:
    """Mean over the batch and over pairs i < j of cos^2(w_i, w_j). w_k (B, K, D) -> scalar in [0, 1]."""
    u = w_k / (jnp.linalg.norm(w_k, axis=-1, keepdims=True) + eps)
    gram = jnp.einsum("bid,bjd->bij", u, u)
    k = w_k.shape[1]
    iu, ju = jnp.triu_indices(k, 1)
    return jnp.mean(gram[:, iu, ju] ** 2)


def pairwise_dot_sq(w_k: jax.Array) -> jax.Array:
    """Mean over the batch and over pairs i < j of <w_i, w_j>^2. w_k (B, K, D) -> scalar."""
    gram = jnp.einsum("bid,bjd->bij", w_k, w_k)
    iu, ju = jnp.triu_indices(w_k.shape[1], 1)
    return jnp.mean(gram[:, iu, ju] ** 2)


def ortho_penalty(w_k: jax.Array | None, form: str = "raw") -> jax.Array:
    """Orthogonality penalty of the paper's <w_i, w_j> = 0 (i != j): mean squared raw dot product (``form``
    "raw", the paper's form as written, the default) or mean squared pairwise cosine ("cosine").

    The cosine form ignores the w_k's scale (the raw one can also be lowered by shrinking every w_k); it measured
    worse on real data (docs/results.md, the ablation), so it is an option. Zero for "moe".
    """
    if w_k is None:
        return jnp.zeros(())
    return pairwise_cosine_sq(w_k) if form == "cosine" else pairwise_dot_sq(w_k)

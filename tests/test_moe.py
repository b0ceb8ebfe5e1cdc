"""Gating network, Ortho-MoE and standard-MoE encoders, orthogonality penalty."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pomp_jax import nn
from pomp_jax.errors import PompInputError, ShapeError
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.kinematic.moe import encoder_apply, encoder_init, gating_apply, ortho_penalty, pairwise_cosine_sq

CFG = KinematicConfig.small(10, 5, 4, expert_hidden=16, d_w=16, gate_hidden=(8,), dropout=0.0)


def _data(b=16, seed=0):
    x = jax.random.normal(jax.random.PRNGKey(seed), (b, CFG.d_x))
    return x, x[:, :CFG.d_gate]


def test_gating_sums_to_one_and_is_positive():
    params = encoder_init(jax.random.PRNGKey(0), CFG)
    _, gate_in = _data()
    alpha = gating_apply(params["gate"], 5.0 * gate_in)
    assert alpha.shape == (16, CFG.n_experts)
    np.testing.assert_allclose(np.asarray(alpha.sum(-1)), 1.0, atol=1e-5)
    assert float(alpha.min()) > 0.0
    # the blend depends on the phase input
    assert float(jnp.abs(alpha[0] - alpha[1]).max()) > 1e-4


def test_ortho_encoder_blends_expert_outputs():
    params = encoder_init(jax.random.PRNGKey(1), CFG)
    x, g = _data()
    w, alpha, w_k = encoder_apply(params, CFG, x, g)
    assert w.shape == (16, CFG.d_w) and w_k.shape == (16, CFG.n_experts, CFG.d_w)
    np.testing.assert_allclose(np.asarray(w), np.asarray(jnp.einsum("bk,bkd->bd", alpha, w_k)), atol=1e-5)
    # expert k is an independent MLP with its own weights
    k = 3
    single = {"layers": [{"w": l["w"][k], "b": l["b"][k]} for l in params["experts"]["layers"]]}
    np.testing.assert_allclose(np.asarray(w_k[:, k]), np.asarray(nn.mlp(single, x)), atol=1e-5)


def test_standard_moe_equals_explicit_weight_blending():
    params = encoder_init(jax.random.PRNGKey(2), CFG)
    x, g = _data(4)
    moe_cfg = CFG.with_(encoder_kind="moe")
    w, alpha, w_k = encoder_apply(params, moe_cfg, x, g)
    assert w_k is None
    for b in range(4):   # build the blended weights W = sum_k alpha_k W_k and run one plain MLP
        blended = {"layers": [{"w": jnp.einsum("k,kio->io", alpha[b], l["w"]), "b": alpha[b] @ l["b"]}
                              for l in params["experts"]["layers"]]}
        np.testing.assert_allclose(np.asarray(w[b]), np.asarray(nn.mlp(blended, x[b:b + 1])[0]), atol=1e-5)
    # same parameter count as the Ortho-MoE (the paper's POMP-MoE ablation)
    assert nn.count_params(params) == nn.count_params(encoder_init(jax.random.PRNGKey(2), moe_cfg))


def test_pairwise_cosine_values():
    eye = jnp.eye(4)[None]                           # orthonormal
    assert float(pairwise_cosine_sq(eye)) == pytest.approx(0.0, abs=1e-7)
    same = jnp.ones((1, 3, 5)) * jnp.array([1.0, 2.0, -3.0])[None, :, None]
    assert float(pairwise_cosine_sq(same)) == pytest.approx(1.0, abs=1e-5)
    assert float(ortho_penalty(None)) == 0.0


def test_raw_ortho_form_penalises_dot_products_not_cosines():
    """The default (the paper's raw <w_i, w_j>^2): scaling the codes scales it by the 4th power, the cosine
    form (the ablation) not at all."""
    from pomp_jax.kinematic.moe import pairwise_dot_sq

    w = jax.random.normal(jax.random.PRNGKey(3), (2, 4, 6))
    gram = jnp.einsum("bid,bjd->bij", w, w)
    iu, ju = jnp.triu_indices(4, 1)
    assert float(ortho_penalty(w)) == pytest.approx(float(jnp.mean(gram[:, iu, ju] ** 2)), rel=1e-5)
    assert CFG.ortho_form == "raw"
    assert float(pairwise_dot_sq(0.5 * w)) == pytest.approx(float(pairwise_dot_sq(w)) / 16, rel=1e-5)
    assert float(ortho_penalty(0.5 * w, "cosine")) == pytest.approx(float(ortho_penalty(w, "cosine")), rel=1e-4)
    assert float(pairwise_dot_sq(jnp.eye(4)[None])) == 0.0
    with pytest.raises(PompInputError, match="ortho_form"):
        replace(CFG, ortho_form="dot")
    with pytest.raises(PompInputError, match="diffusion_weight"):
        replace(CFG, diffusion_weight=-1.0)


def test_shape_errors_are_clear():
    params = encoder_init(jax.random.PRNGKey(0), CFG)
    x, g = _data()
    with pytest.raises(ShapeError, match="gate_in"):
        encoder_apply(params, CFG, x, g[:, :2])
    with pytest.raises(ShapeError, match="x"):
        encoder_apply(params, CFG, x[:, :3], g)


@pytest.mark.parametrize("form", ["raw", "cosine"])
def test_penalty_makes_expert_outputs_more_orthogonal(form):
    """Same random regression task trained with and without the penalty (either form): the pairwise cos^2 is
    lower with it."""
    cfg = CFG
    key = jax.random.PRNGKey(3)
    x = jax.random.normal(key, (64, cfg.d_x))
    g = x[:, :cfg.d_gate]
    y = jnp.tanh(x @ jax.random.normal(jax.random.PRNGKey(4), (cfg.d_x, 6)))
    p0 = {"enc": encoder_init(jax.random.PRNGKey(5), cfg), "head": nn.dense_init(jax.random.PRNGKey(6), cfg.d_w, 6)}
    opt = optax.adam(3e-3)

    def loss(p, weight):
        w, _, w_k = encoder_apply(p["enc"], cfg, x, g)
        return jnp.mean((nn.dense(p["head"], w) - y) ** 2) + weight * ortho_penalty(w_k, form)

    @jax.jit
    def train(p, weight):
        def body(carry, _):
            p, s = carry
            grads = jax.grad(loss)(p, weight)
            up, s = opt.update(grads, s, p)
            return (optax.apply_updates(p, up), s), None
        (p, _), _ = jax.lax.scan(body, (p, opt.init(p)), None, length=100)
        _, _, w_k = encoder_apply(p["enc"], cfg, x, g)
        return pairwise_cosine_sq(w_k)

    _, _, wk0 = encoder_apply(p0["enc"], cfg, x, g)
    before = float(pairwise_cosine_sq(wk0))
    without = float(train(p0, 0.0))
    with_pen = float(train(p0, 1.0))
    assert with_pen < 0.5 * without, (before, without, with_pen)
    assert with_pen < before

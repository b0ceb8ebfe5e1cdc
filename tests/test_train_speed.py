"""The fast training step computes the same math as the reference formulation.

The reference is the sampling chain as it was written before the speed-up (``reference_sample`` below: one
``lax.scan`` over every reverse step, each drawing its noise, the last one scaled by 0). ``diffusion.sample``
unrolls short chains and skips that last draw; the loss of paper eq. 5 and its gradients must agree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pomp_jax.kinematic import diffusion as D
from pomp_jax.kinematic import model as M
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.kinematic.model import kinematic_init, kinematic_loss

CFG = KinematicConfig.small(12, 10, 4, gate_slice=(0, 4), n_experts=4)


def reference_sample(x0_fn, cfg, z_T, key, gamma, *, steps, variance=None, unroll=None):
    """The chain as a ``lax.scan`` over every step, every step drawing noise (the formulation before)."""
    variance = cfg.variance if variance is None else variance
    co = D.step_coefficients(cfg, steps)
    var = D.reverse_variance(co, jnp.asarray(gamma)[co["t"]], variance)
    noise_scale = jnp.where(jnp.asarray(co["s"]) == 0, 0.0, jnp.sqrt(var))
    xs = (jnp.asarray(co["t"], jnp.int32), jnp.asarray(co["abar_t"], jnp.float32),
          jnp.asarray(co["abar_s"], jnp.float32), jnp.asarray(co["lam2"], jnp.float32), noise_scale,
          jax.random.split(key, steps))
    b = z_T.shape[0]

    def step(z, inp):
        t, ab_t, ab_s, lam2, sd, k = inp
        x0 = x0_fn(z, jnp.full((b,), t, jnp.int32))
        eps = (z - jnp.sqrt(ab_t) * x0) / jnp.sqrt(1.0 - ab_t)
        mean = jnp.sqrt(ab_s) * x0 + jnp.sqrt(jnp.maximum(1.0 - ab_s - lam2, 0.0)) * eps
        return mean + sd * jax.random.normal(k, z.shape, z.dtype), None

    return jax.lax.scan(step, z_T, xs)[0]


def _batch(b=16):
    kx, ky = jax.random.split(jax.random.PRNGKey(1))
    return {"x": jax.random.normal(kx, (b, CFG.d_x)), "y": jax.random.normal(ky, (b, CFG.d_y))}


@pytest.mark.parametrize("steps", [1, 2, 5, 20])
@pytest.mark.parametrize("unroll", [None, True, False])
def test_sample_equals_reference(steps, unroll):
    """Same z0 as the reference chain to 1e-6 (float32 rounding of differently fused code), any unrolling."""
    w = jnp.linspace(-1.0, 1.0, 40).reshape(4, 10)
    x0_fn = lambda z, n: jnp.tanh(z * 0.7 + w) * (1.0 + n[:, None, None] / 1000.0)  # noqa: E731
    z_T = jax.random.normal(jax.random.PRNGKey(2), (3, 4, 10))
    gamma = jax.random.uniform(jax.random.PRNGKey(3), (CFG.n_diffusion + 1,))
    new = jax.jit(lambda z, k, g: D.sample(x0_fn, CFG, z, k, g, steps=steps, unroll=unroll))
    ref = jax.jit(lambda z, k, g: reference_sample(x0_fn, CFG, z, k, g, steps=steps))
    a, b = new(z_T, jax.random.PRNGKey(4), gamma), ref(z_T, jax.random.PRNGKey(4), gamma)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-6)


def test_training_loss_and_gradients_equal_reference(monkeypatch):
    """kinematic_loss (Ortho-MoE, dropout on, 5-step training chain): loss, aux and every parameter gradient
    of the fast chain equal the reference's within float32 tolerance (rtol 1e-5, atol 1e-6)."""
    params = kinematic_init(jax.random.PRNGKey(0), CFG)
    batch, key = _batch(), jax.random.PRNGKey(5)
    grad = lambda: jax.jit(jax.value_and_grad(lambda p: kinematic_loss(p, CFG, batch, key), has_aux=True))(params)  # noqa: E731
    (l_new, aux_new), g_new = grad()
    monkeypatch.setattr(M.diffusion, "sample", reference_sample)
    (l_ref, aux_ref), g_ref = grad()
    assert float(l_new) == pytest.approx(float(l_ref), rel=1e-5)
    for k in aux_ref:
        assert float(aux_new[k]) == pytest.approx(float(aux_ref[k]), rel=1e-5, abs=1e-7)
    for a, b in zip(jax.tree_util.tree_leaves(g_new), jax.tree_util.tree_leaves(g_ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert max(float(jnp.abs(a).max()) for a in jax.tree_util.tree_leaves(g_new["denoiser"])) > 0


def _flops(f, *args) -> float:
    ca = jax.jit(f).lower(*args).compile().cost_analysis()
    return float((ca[0] if isinstance(ca, list) else ca)["flops"])


def test_cost_analysis_counts_every_unrolled_step():
    """XLA's cost analysis counts a while loop's body once: the scanned chain's count stays flat in the
    number of steps, the unrolled chain's grows with it (why bench_train counts the unrolled step)."""
    w = jax.random.normal(jax.random.PRNGKey(0), (10, 10))
    x0_fn = lambda z, n: jnp.tanh(z @ w)  # noqa: E731
    z_T = jax.random.normal(jax.random.PRNGKey(2), (64, 4, 10))
    gamma = jnp.ones(CFG.n_diffusion + 1)
    count = lambda steps, unroll: _flops(lambda z: D.sample(x0_fn, CFG, z, jax.random.PRNGKey(1), gamma,  # noqa: E731
                                                            steps=steps, unroll=unroll), z_T)
    assert count(8, True) > 3.0 * count(2, True)
    assert count(8, False) < 1.5 * count(2, False)

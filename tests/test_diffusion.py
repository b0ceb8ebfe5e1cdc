"""Diffusion schedule, DDIM / Analytic-DPM reverse process, Gamma Monte-Carlo estimate (oracle predictors)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pomp_jax.errors import PompInputError
from pomp_jax.kinematic import diffusion as D
from pomp_jax.kinematic.config import KinematicConfig

CFG = KinematicConfig.small(4, 6, 2)          # N = 1000, linear 1e-4..0.02, lambda^2 = beta_tilde
AB = D.alpha_bars(CFG)
SHAPE = (8, 6)                                # (K codes, D_y) per sample
MU = jnp.linspace(-1.0, 1.0, 48).reshape(SHAPE)
S = 0.5                                       # data ~ N(MU, S^2 I)


def gaussian_oracle(z, n):
    """Exact E[z0 | z_n] for data N(MU, S^2 I)."""
    ab = jnp.asarray(AB, jnp.float32)[n][:, None, None]
    return MU + jnp.sqrt(ab) * S ** 2 / (ab * S ** 2 + 1.0 - ab) * (z - jnp.sqrt(ab) * MU)


def test_schedule_and_timesteps():
    b = D.betas(CFG)
    assert b.shape == (1001,) and b[0] == 0.0
    assert b[1] == pytest.approx(1e-4) and b[-1] == pytest.approx(0.02)
    assert AB[0] == 1.0 and np.all(np.diff(AB) < 0) and AB[-1] < 1e-4
    np.testing.assert_array_equal(D.timesteps(1000, 5), [200, 400, 600, 800, 1000])
    np.testing.assert_array_equal(D.timesteps(1000, 1), [1000])
    with pytest.raises(PompInputError):
        D.timesteps(10, 11)


@pytest.mark.parametrize("steps", [1, 5])
def test_point_mass_oracle_recovers_z0(steps):
    """With the exact predictor of a one-point data set, the reverse chain lands on z0 (noise and all)."""
    z0 = jnp.sin(jnp.arange(3 * 48, dtype=jnp.float32)).reshape((3,) + SHAPE)

    @jax.jit
    def run(key):
        k1, k2, k3 = jax.random.split(key, 3)
        zT = D.q_sample(jnp.full((3,), AB[-1], jnp.float32), z0, jax.random.normal(k1, z0.shape))
        gamma = jax.random.uniform(k2, (1001,))
        return D.sample(lambda z, n: z0, CFG, zT, k3, gamma, steps=steps)

    np.testing.assert_allclose(np.asarray(run(jax.random.PRNGKey(3))), np.asarray(z0), atol=1e-4)


def test_sampler_jittable_deterministic_per_key():
    f = jax.jit(lambda zT, key, gamma: D.sample(gaussian_oracle, CFG, zT, key, gamma, steps=5))
    zT = jax.random.normal(jax.random.PRNGKey(5), (4,) + SHAPE)
    gamma = D.initial_gamma(CFG) * 0.5
    a = f(zT, jax.random.PRNGKey(7), gamma)
    b = f(zT, jax.random.PRNGKey(7), gamma)
    c = f(zT, jax.random.PRNGKey(8), gamma)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(jnp.abs(a - c).max()) > 1e-3
    assert bool(jnp.all(jnp.isfinite(a)))


def _true_gamma(t):
    """For isotropic Gaussian data E||eps*||^2 / d = bbar / (abar S^2 + bbar)."""
    return (1.0 - AB[t]) / (AB[t] * S ** 2 + 1.0 - AB[t])


def test_gamma_monte_carlo_matches_gaussian_closed_form():
    pts = D.gamma_points(CFG, (1, 5))
    est = jax.jit(lambda k0, k1: D.estimate_gamma_at(
        gaussian_oracle, CFG, MU + S * jax.random.normal(k0, (512,) + SHAPE), k1, pts))
    est = np.asarray(est(jax.random.PRNGKey(9), jax.random.PRNGKey(10)))
    np.testing.assert_allclose(est, _true_gamma(pts), rtol=0.03)
    table = np.asarray(D.gamma_table(CFG, pts, jnp.asarray(est)))
    assert table.shape == (1001,) and table[0] == 1.0 and np.all((table >= 0) & (table <= 1))
    np.testing.assert_allclose(table[pts], np.clip(est, 0, 1), rtol=1e-6)


@pytest.mark.parametrize("steps", [5, 1000])
def test_analytic_variance_is_the_exact_gaussian_reverse_variance(steps):
    """With the true Gamma, Analytic-DPM's variance equals Var(z_s | z_t) of Gaussian data (its optimum)."""
    co = D.step_coefficients(CFG, steps)
    t, s = co["t"], co["s"]
    var = co["lam2"] + co["c2"] * (1.0 - _true_gamma(t))
    v_s, v_t = AB[s] * S ** 2 + 1 - AB[s], AB[t] * S ** 2 + 1 - AB[t]
    exact = v_s - AB[t] / AB[s] * v_s ** 2 / v_t
    keep = s > 0
    np.testing.assert_allclose(var[keep], exact[keep], rtol=1e-6, atol=1e-12)


def test_analytic_variance_between_ddim_and_ddpm_bounds():
    """Every step: lambda^2 <= sigma^2 <= lambda^2 + c^2. Consecutive steps with lambda^2 = beta_tilde: that is
    [beta_tilde_n, beta_n / alpha_n] (beta_n / alpha_n is the analytic upper end, within 2.1% of beta_n);
    lambda = 0 (DDIM): [0, c^2]."""
    b = D.betas(CFG)
    n = np.arange(1, 1001)
    co = D.step_coefficients(CFG, 1000)
    order = co["t"]                                        # N ... 1
    beta_tilde = (1 - AB[n - 1]) / (1 - AB[n]) * b[n]
    np.testing.assert_allclose(co["lam2"], beta_tilde[order - 1], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(co["lam2"] + co["c2"], (b[n] / (1 - b[n]))[order - 1], rtol=1e-9)
    assert np.all(b[n] / (1 - b[n]) <= 1.021 * b[n])
    gammas = {"random": jax.random.uniform(jax.random.PRNGKey(11), (1001,), minval=-0.5, maxval=1.5),
              "gaussian": jnp.asarray(_true_gamma(np.arange(1001)), jnp.float32)}
    for lam in ("ddpm", "ddim"):
        for steps in (1, 5, 1000):
            co = D.step_coefficients(CFG.with_(lambda_kind=lam), steps)
            for g in gammas.values():
                var = np.asarray(D.reverse_variance(co, g[co["t"]]), np.float64)
                lo, hi = co["lam2"], co["lam2"] + co["c2"]
                assert np.all(var >= lo * (1 - 1e-5) - 1e-12) and np.all(var <= hi * (1 + 1e-5) + 1e-12)
                if lam == "ddim":
                    np.testing.assert_array_equal(co["lam2"], 0.0)

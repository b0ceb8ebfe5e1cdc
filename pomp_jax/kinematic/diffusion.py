"""Gaussian diffusion over motion codes: linear beta schedule, DDIM reverse on a sub-sequence tau, Analytic-DPM
optimal reverse variance (Bao et al. 2022) with a Monte-Carlo estimate of Gamma_n = E||eps_theta||^2 / d.

Notation (paper eqs. 3-4, 1-indexed steps n in [1, N]): alpha_n = 1 - beta_n, abar_n = prod_{i<=n} alpha_i,
bbar_n = 1 - abar_n, abar_0 = 1. For one reverse step from t = tau_i to s = tau_{i-1} (tau_0 = 0):

    x0_hat = (z_t - sqrt(bbar_t) eps) / sqrt(abar_t)                                           (eq. 4)
    mean   = sqrt(abar_s) x0_hat + sqrt(bbar_s - lambda^2) eps                                  (eq. 3)
    var    = lambda^2 + (sqrt(abar_s bbar_t / abar_t) - sqrt(bbar_s - lambda^2))^2 (1 - Gamma_t)   (Analytic-DPM)

lambda^2 = bbar_s / bbar_t * (1 - abar_t / abar_s) ("ddpm": the DDPM posterior variance beta_tilde of the
skip; for consecutive steps bbar_{n-1} / bbar_n * beta_n, the paper's section 4.1 choice) or 0 ("ddim").
Gamma is clipped to [0, 1], so lambda^2 <= var <= lambda^2 + c^2. The last step (s = 0) returns the mean.
The paper writes the same variance as lambda^2 + (sqrt(abar_s) - sqrt(abar_t) k_t)^2 sigma_hat_t^2 with
k_t = sqrt((bbar_s - lambda^2) / bbar_t) and sigma_hat_t^2 = bbar_t / abar_t (1 - Gamma_t): expand to get the
line above.

The denoiser here predicts z0 (x0-parameterisation); eps_theta is derived from it by the identity of eq. 4,
``eps = (z_t - sqrt(abar_t) x0_hat) / sqrt(bbar_t)``, so eqs. 3-4 and Gamma use exactly that eps_theta.
Functions that take ``x0_fn`` call it as ``x0_fn(z (B, ...), n (B,) int32) -> x0_hat (B, ...)``.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.kinematic.config import KinematicConfig

X0Fn = Callable[[jax.Array, jax.Array], jax.Array]
MAX_UNROLL = 16          # chains up to this many steps are unrolled by ``sample``


# -------------------------------------------------------------------------------------------- schedule
def betas(cfg: KinematicConfig) -> np.ndarray:
    """(N+1,) float64; betas[0] = 0, betas[1..N] linear from beta_start to beta_end (DDPM/DDIM schedule)."""
    return np.concatenate([[0.0], np.linspace(cfg.beta_start, cfg.beta_end, cfg.n_diffusion, dtype=np.float64)])


def alpha_bars(cfg: KinematicConfig) -> np.ndarray:
    """(N+1,) float64 cumulative products abar_n; abar_0 = 1."""
    return np.cumprod(1.0 - betas(cfg))


def timesteps(n_diffusion: int, steps: int) -> np.ndarray:
    """Even sub-sequence tau of [1..N] with dim(tau) = steps: tau_i = round(i N / steps), i = 1..steps."""
    if not 1 <= steps <= n_diffusion:
        raise PompInputError(f"steps={steps}; expected 1 <= steps <= N={n_diffusion}", field="steps")
    tau = np.round(np.arange(1, steps + 1) * n_diffusion / steps).astype(np.int64)
    if np.any(np.diff(tau) <= 0):
        raise PompInputError(f"steps={steps} gives repeated timesteps", field="steps")
    return tau


def step_coefficients(cfg: KinematicConfig, steps: int) -> dict[str, np.ndarray]:
    """Per reverse step, in sampling order (t = N first): t, s, abar_t, abar_s, lam2, c2 (all (steps,)).

    var = lam2 + c2 * (1 - Gamma_t); c2 = (sqrt(abar_s bbar_t / abar_t) - sqrt(bbar_s - lam2))^2.
    """
    ab = alpha_bars(cfg)
    tau = timesteps(cfg.n_diffusion, steps)
    t = tau[::-1]
    s = np.concatenate([[0], tau[:-1]])[::-1]
    ab_t, ab_s = ab[t], ab[s]
    bb_t, bb_s = 1.0 - ab_t, 1.0 - ab_s
    if cfg.lambda_kind == "ddpm":
        lam2 = bb_s / bb_t * (1.0 - ab_t / ab_s)
    else:
        lam2 = np.zeros_like(ab_t)
    c2 = (np.sqrt(ab_s * bb_t / ab_t) - np.sqrt(np.maximum(bb_s - lam2, 0.0))) ** 2
    return {"t": t, "s": s, "abar_t": ab_t, "abar_s": ab_s, "lam2": lam2, "c2": c2}


def reverse_variance(coeffs: dict[str, np.ndarray], gamma_t: jax.Array, variance: str = "analytic") -> jax.Array:
    """sigma^2 per step (steps,): Analytic-DPM (Gamma clipped to [0, 1]) or the fixed lambda^2."""
    lam2 = jnp.asarray(coeffs["lam2"], jnp.float32)
    if variance == "fixed":
        return lam2
    g = jnp.clip(jnp.asarray(gamma_t, jnp.float32), 0.0, 1.0)
    return lam2 + jnp.asarray(coeffs["c2"], jnp.float32) * (1.0 - g)


# ------------------------------------------------------------------------------------------ transforms
def q_sample(abar_n: jax.Array, z0: jax.Array, eps: jax.Array) -> jax.Array:
    """Forward process q(z_n | z0): sqrt(abar_n) z0 + sqrt(1 - abar_n) eps; abar_n (B,) broadcast over z0."""
    a = abar_n.reshape(abar_n.shape + (1,) * (z0.ndim - abar_n.ndim))
    return jnp.sqrt(a) * z0 + jnp.sqrt(1.0 - a) * eps


def eps_from_x0(abar_n: jax.Array, z_n: jax.Array, x0: jax.Array) -> jax.Array:
    """eps = (z_n - sqrt(abar_n) x0) / sqrt(1 - abar_n)."""
    a = abar_n.reshape(abar_n.shape + (1,) * (z_n.ndim - abar_n.ndim))
    return (z_n - jnp.sqrt(a) * x0) / jnp.sqrt(1.0 - a)


def abar_table(cfg: KinematicConfig) -> jax.Array:
    return jnp.asarray(alpha_bars(cfg), jnp.float32)


# ------------------------------------------------------------------------------------------- sampling
def sample(x0_fn: X0Fn, cfg: KinematicConfig, z_T: jax.Array, key: jax.Array, gamma: jax.Array, *,
           steps: int, variance: str | None = None, unroll: bool | None = None) -> jax.Array:
    """DDIM / Analytic-DPM reverse process on tau (dim(tau) = steps) from z_T ~ N(0, I) to z0.

    z_T (B, ...); gamma (N+1,) Gamma_n table (ignored for variance="fixed"). Deterministic given ``key``
    (step i draws its noise from ``split(key, steps)[i]``); jittable with ``steps`` and ``cfg`` static.
    ``unroll`` (default: chains of up to ``MAX_UNROLL`` steps): the steps as straight-line code instead of a
    ``lax.scan`` (the same values; XLA fuses across steps and its cost analysis sees every step). The last
    step (s = 0) returns its mean: its noise scale is 0, so it draws no noise. Returns z0 (B, ...).
    """
    variance = cfg.variance if variance is None else variance
    unroll = steps <= MAX_UNROLL if unroll is None else unroll
    co = step_coefficients(cfg, steps)
    var = reverse_variance(co, jnp.asarray(gamma)[co["t"]], variance)
    noise_scale = jnp.where(jnp.asarray(co["s"]) == 0, 0.0, jnp.sqrt(var))
    xs = (jnp.asarray(co["t"], jnp.int32), jnp.asarray(co["abar_t"], jnp.float32),
          jnp.asarray(co["abar_s"], jnp.float32), jnp.asarray(co["lam2"], jnp.float32), noise_scale,
          jax.random.split(key, steps))
    b = z_T.shape[0]

    def mean_of(z, t, ab_t, ab_s, lam2):
        x0 = x0_fn(z, jnp.full((b,), t, jnp.int32))
        eps = (z - jnp.sqrt(ab_t) * x0) / jnp.sqrt(1.0 - ab_t)
        return jnp.sqrt(ab_s) * x0 + jnp.sqrt(jnp.maximum(1.0 - ab_s - lam2, 0.0)) * eps

    def step(z, inp):
        t, ab_t, ab_s, lam2, sd, k = inp
        return mean_of(z, t, ab_t, ab_s, lam2) + sd * jax.random.normal(k, z.shape, z.dtype), None

    noisy = jax.tree_util.tree_map(lambda a: a[:-1], xs)             # every step but the last (s = 0)
    if unroll:
        z = z_T
        for i in range(steps - 1):
            z, _ = step(z, jax.tree_util.tree_map(lambda a: a[i], noisy))
    else:
        z, _ = jax.lax.scan(step, z_T, noisy)
    return mean_of(z, *(a[-1] for a in xs[:4]))


# --------------------------------------------------------------------------------- Analytic-DPM Gamma
def gamma_points(cfg: KinematicConfig, step_counts: Sequence[int]) -> np.ndarray:
    """Sorted union of the timesteps used by the given step counts (where Gamma is estimated)."""
    return np.unique(np.concatenate([timesteps(cfg.n_diffusion, s) for s in step_counts]))


def estimate_gamma_at(x0_fn: X0Fn, cfg: KinematicConfig, z0: jax.Array, key: jax.Array,
                      points: np.ndarray) -> jax.Array:
    """Monte-Carlo Gamma_n = E ||eps_theta(z_n, n)||^2 / d at the given n, z_n ~ q(z_n | z0). -> (len(points),)

    z0 (B, ...) are samples of the code distribution (one fresh noise draw each); d = prod(z0.shape[1:]).
    """
    ab = abar_table(cfg)
    b = z0.shape[0]

    def one(n, k):
        abn = jnp.full((b,), ab[n])
        z_n = q_sample(abn, z0, jax.random.normal(k, z0.shape, z0.dtype))
        eps = eps_from_x0(abn, z_n, x0_fn(z_n, jnp.full((b,), n, jnp.int32)))
        return jnp.mean(eps ** 2)

    pts = jnp.asarray(points, jnp.int32)
    return jax.lax.map(lambda a: one(*a), (pts, jax.random.split(key, len(points))))


def gamma_table(cfg: KinematicConfig, points: np.ndarray, values: jax.Array) -> jax.Array:
    """(N+1,) table: linear interpolation of the estimates over n (held constant beyond the ends), Gamma_0 = 1,
    clipped to [0, 1]."""
    n = jnp.arange(cfg.n_diffusion + 1, dtype=jnp.float32)
    g = jnp.interp(n, jnp.asarray(points, jnp.float32), jnp.asarray(values, jnp.float32))
    return jnp.clip(g.at[0].set(1.0), 0.0, 1.0)


def initial_gamma(cfg: KinematicConfig) -> jax.Array:
    """Gamma = 1 everywhere (before any estimate): the variance falls back to its lower bound lambda^2."""
    return jnp.ones((cfg.n_diffusion + 1,), jnp.float32)

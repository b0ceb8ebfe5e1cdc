"""Kinematic module end to end: parameter count of the paper preset, inference, loss, Gamma, overfitting."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pomp_jax.errors import PompInputError
from pomp_jax.kinematic import (KinematicConfig, count_params, kinematic_apply, kinematic_estimate_gamma,
                                kinematic_init, make_eval_fn, make_loss_fn,
                                trainable_mask)
from pomp_jax.kinematic.model import _gate_input

D_X, D_Y, D_G = 12, 6, 4
TINY = KinematicConfig.small(D_X, D_Y, D_G, expert_hidden=16, d_w=16, den_hidden=16, time_dim=8,
                             gate_hidden=(8,), dropout=0.0, n_diffusion=100)
OPT = optax.adam(1e-2)
apply_jit = jax.jit(kinematic_apply, static_argnames=("cfg", "train", "steps"))


def _batch(b=8, seed=1):
    x = jax.random.normal(jax.random.PRNGKey(seed), (b, D_X))
    return {"x": x, "y": jnp.sin(2.0 * x[:, D_G:D_G + D_Y]) + 0.5, "gate_in": x[:, :D_G]}


@jax.jit
def train_step(p, s, batch, key):
    (loss, aux), grads = jax.value_and_grad(make_loss_fn(TINY), has_aux=True)(p, batch, key)
    up, s = OPT.update(grads, s, p)
    return optax.apply_updates(p, up), s, loss, aux, grads


@pytest.fixture(scope="module")
def params():
    return jax.jit(kinematic_init, static_argnums=1)(jax.random.PRNGKey(0), TINY)


@pytest.mark.parametrize("kind", ["ortho", "moe"])
def test_paper_preset_parameter_count(kind):
    cfg = KinematicConfig.paper(encoder_kind=kind)
    shapes = jax.eval_shape(lambda k: kinematic_init(k, cfg, 544, 388, 130), jax.random.PRNGKey(0))
    n = count_params(shapes)
    print(f"paper {kind}: {n} parameters")
    assert abs(n - 22.45e6) / 22.45e6 < 0.005
    with pytest.raises(PompInputError):
        kinematic_init(jax.random.PRNGKey(0), cfg, 545, 388, 130)


def test_medium_preset_keeps_the_paper_structure_at_3_to_5_million_parameters():
    """``medium`` (issue 22): the paper's structure, widths x 3/8; at least 3 M parameters on the paper's layout
    and on a 22-joint layout (Bandai-2's), and its PFNN the published width x 3/8."""
    from pomp_jax.kinematic.config import PFNNConfig
    from pomp_jax.motion.layout import MotionLayout
    paper, medium = KinematicConfig.paper(), KinematicConfig.medium(544, 388, 130)
    assert (medium.n_experts, medium.den_blocks, medium.gate_hidden) == (paper.n_experts, paper.den_blocks,
                                                                         paper.gate_hidden)
    assert medium.expert_hidden * 8 == paper.expert_hidden * 3 and medium.d_w * 8 == paper.d_w * 3
    for lay in (None, MotionLayout(num_joints=22, num_colliders=18, phase_channels=5, trajectory_samples=13)):
        cfg = medium if lay is None else KinematicConfig.from_layout(lay, "medium")
        shapes = jax.eval_shape(lambda k, c=cfg: kinematic_init(k, c), jax.random.PRNGKey(0))
        assert 3e6 <= count_params(shapes) <= 5e6
    assert PFNNConfig.medium(544, 388).hidden * 8 == PFNNConfig.paper().hidden * 3
    with pytest.raises(PompInputError):
        KinematicConfig.from_layout(MotionLayout(num_joints=22, num_colliders=18, phase_channels=5,
                                                 trajectory_samples=13), "large")


def test_inference_shape_determinism_and_steps(params):
    b = _batch()
    y1 = apply_jit(params, TINY, b["x"], b["gate_in"], key=jax.random.PRNGKey(3))
    y2 = apply_jit(params, TINY, b["x"], b["gate_in"], key=jax.random.PRNGKey(3))
    y3 = apply_jit(params, TINY, b["x"], b["gate_in"], key=jax.random.PRNGKey(4))
    assert y1.shape == (8, D_Y) and bool(jnp.all(jnp.isfinite(y1)))
    np.testing.assert_array_equal(np.asarray(y1), np.asarray(y2))
    assert float(jnp.abs(y1 - y3).max()) > 1e-6
    y_one = apply_jit(params, TINY, b["x"], b["gate_in"], key=jax.random.PRNGKey(3), steps=1)
    assert y_one.shape == (8, D_Y) and float(jnp.abs(y_one - y1).max()) > 1e-6


def test_config_from_layout():
    from pomp_jax.motion.layout import MotionLayout
    lay = MotionLayout(num_joints=31, num_colliders=15, phase_channels=5, trajectory_samples=13)
    cfg = KinematicConfig.from_layout(lay, "small")
    assert (cfg.d_x, cfg.d_y, cfg.d_gate) == (lay.d_x, lay.d_y, 2 * 5 * 13)
    assert cfg.gate_slice == (lay.gate_slice.start, lay.gate_slice.stop)
    shapes = jax.eval_shape(lambda k: kinematic_init(k, KinematicConfig.from_layout(lay)), jax.random.PRNGKey(0))
    print(f"paper preset on MotionLayout(31, 15, 5, 13): d_x={lay.d_x} d_y={lay.d_y} {count_params(shapes)} params")


def test_gate_input_from_batch_or_slice():
    b = _batch()
    np.testing.assert_array_equal(np.asarray(_gate_input(TINY.with_(gate_slice=(0, D_G)), {"x": b["x"]})),
                                  np.asarray(b["x"][:, :D_G]))
    with pytest.raises(PompInputError):
        _gate_input(TINY, {"x": b["x"]})
    with pytest.raises(PompInputError):
        TINY.with_(gate_slice=(0, D_G + 1))


def test_loss_terms_gradients_overfit(params):
    """One jitted train step: loss terms add up, Gamma gets no gradient, and 8 samples are overfit (>10x)."""
    b = _batch(8)
    s = OPT.init(params)
    p, s, loss, aux, grads = train_step(params, s, b, jax.random.PRNGKey(5))
    total = aux["rec"] + TINY.diffusion_weight * aux["denoise"] + TINY.ortho_weight * aux["ortho"]
    assert float(loss) == pytest.approx(float(total), rel=1e-5)
    assert float(jnp.abs(grads["state"]["gamma"]).max()) == 0.0          # Gamma is not trained
    assert float(jnp.abs(grads["encoder"]["experts"]["layers"][0]["w"]).max()) > 0.0
    assert float(jnp.abs(grads["denoiser"]["z_out"]["w"]).max()) > 0.0
    mask = trainable_mask(params)
    assert mask["state"]["gamma"] is False and mask["encoder"]["gate"]["layers"][0]["w"] is True

    def eval_mse(q):
        y = apply_jit(q, TINY, b["x"], b["gate_in"], key=jax.random.PRNGKey(8))
        return float(jnp.mean((y - b["y"]) ** 2))

    before = eval_mse(params)
    ev = jax.jit(make_eval_fn(TINY, seed=8))
    assert float(ev(params, b)) == pytest.approx(before, rel=1e-5)
    losses = [float(loss)]
    for i in range(300):
        p, s, loss, _, _ = train_step(p, s, b, jax.random.PRNGKey(100 + i))
        losses.append(float(loss))
    after = eval_mse(p)
    assert after < before / 10.0, (before, after)
    assert np.mean(losses[-10:]) < losses[0] / 10.0, (losses[0], losses[-10:])


def test_gamma_estimate_is_stored(params):
    b = _batch(32)
    est = jax.jit(kinematic_estimate_gamma, static_argnames=("cfg", "step_counts", "with_estimates"))
    new, (pts, raw) = est(params, TINY, b["x"], b["gate_in"], jax.random.PRNGKey(6), with_estimates=True)
    g = np.asarray(new["state"]["gamma"])
    pts, raw = np.asarray(pts), np.asarray(raw)
    assert set(pts.tolist()) == {20, 40, 60, 80, 100}                     # tau of 5 steps (and of 1 step)
    assert g.shape == (TINY.n_diffusion + 1,) and np.all((g >= 0) & (g <= 1)) and g[0] == 1.0
    assert np.all(np.isfinite(raw)) and np.all(raw > 0)
    np.testing.assert_allclose(g[pts], np.clip(raw, 0.0, 1.0), rtol=1e-6)
    assert new["encoder"] is params["encoder"] or jax.tree_util.tree_all(
        jax.tree_util.tree_map(lambda a, c: bool(jnp.all(a == c)), new["encoder"], params["encoder"]))


def test_input_noise_perturbs_only_the_pose_columns_in_training(params):
    """input_noise adds noise to the noise_slices columns of x in the loss only: a change to a column outside
    them (the gating phase) is not masked by noise, and with noise 0 the loss is the plain one."""
    from pomp_jax.kinematic.model import kinematic_loss
    from pomp_jax.motion.layout import MotionLayout
    lay = MotionLayout(num_joints=22, num_colliders=18, phase_channels=5, trajectory_samples=13)
    full = KinematicConfig.from_layout(lay, "small")
    assert [b - a for a, b in full.noise_slices] == [3, 66, 66]          # root velocity, positions, velocities
    b, key = _batch(8), jax.random.PRNGKey(3)
    noisy = TINY.with_(input_noise=0.5, noise_slices=((D_G, D_X),))
    plain = float(kinematic_loss(params, TINY, b, key)[0])
    assert float(kinematic_loss(params, TINY.with_(noise_slices=((D_G, D_X),)), b, key)[0]) == plain
    assert float(kinematic_loss(params, noisy, b, key)[0]) != pytest.approx(plain, rel=1e-6)
    # the noise goes to those columns only: the same loss as the plain one on x with that noise added by hand
    eps = jax.random.normal(jax.random.fold_in(key, 7), b["x"].shape)
    by_hand = dict(b, x=b["x"].at[:, D_G:].add(0.5 * eps[:, D_G:]))
    assert float(kinematic_loss(params, noisy, b, key)[0]) == pytest.approx(
        float(kinematic_loss(params, TINY, by_hand, key)[0]), rel=1e-5)
    with pytest.raises(PompInputError, match="noise_slices"):
        TINY.with_(input_noise=0.1)
    with pytest.raises(PompInputError, match="input_noise"):
        TINY.with_(input_noise=-0.1, noise_slices=((0, 1),))

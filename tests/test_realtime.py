"""``realtime.HostLoop`` (C MuJoCo around the loop's jitted stages) against the all-MJX ``loop.rollout``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pomp_jax import loop as L
from pomp_jax.controls import stack_controls
from pomp_jax.errors import PompInputError
from pomp_jax.realtime import HostLoop
from pomp_jax.sim.character import build_character
from pomp_jax.sim.pd import PDConfig
from pomp_jax.sim.perturb import Pushes
from pomp_jax.sim.step import SimConfig, make_sim
from tests.test_loop import FPS, _controls, skeleton_m, tiny_models


@pytest.fixture(scope="module")
def setup():
    ch = build_character(skeleton_m())
    sim = make_sim(ch, config=SimConfig(fps=FPS, substeps=8, pd=PDConfig(root_torque_limit=1000.0)))
    # the anchor and clip of the measured parity run (both stages are the loop's own, whatever the options;
    # with the default kinematic anchor a random network amplifies the float32 / float64 differences faster)
    models = tiny_models(sim, anchor="simulated", input_clip=None)
    hips = sim.body_id("Hips")
    pushes = Pushes(jnp.array([[hips], [hips]], jnp.int32), jnp.array([[1], [1]], jnp.int32),
                    jnp.array([[2], [2]], jnp.int32),
                    jnp.array([[[0.0, 0.0, 0.0]], [[30.0 * FPS, 0.0, 0.0]]], jnp.float32), jnp.zeros((2, 1, 3)))
    keys = jnp.stack([jax.random.PRNGKey(10), jax.random.PRNGKey(11)])
    xz, yaw = jnp.array([[0.0, 0.0], [2.0, -1.0]]), jnp.array([0.0, 0.7])
    controls = jax.tree_util.tree_map(jnp.asarray, stack_controls(list(_controls())))
    _, mjx_out = L.batch_rollout_jit(models, L.batch_init(models, keys, xz, yaw, pushes=pushes), controls)
    host = HostLoop(models, 2, lift_targets=False, ramp_seconds=0.0)     # as the MJX loop
    _, host_out = host.rollout(host.init(keys, xz, yaw, pushes=pushes), controls)
    return models, mjx_out, host_out


def test_host_loop_matches_the_mjx_loop(setup):
    _, m, h = setup
    assert h.sim_positions.shape == m.sim_positions.shape
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(h))
    assert not np.asarray(h.failed).any()
    # same network, same keys: the first frame's target pose is the same pose (the state starts equal)
    np.testing.assert_allclose(np.asarray(h.target_positions[:, 0]), np.asarray(m.target_positions[:, 0]),
                               atol=1e-5)
    # float64 C MuJoCo vs float32 MJX: the same targets give joint positions within 2 mm after one frame; the
    # closed loop with a random network then amplifies the difference (the open-loop MJX/C test in
    # test_sim_step allows 2.5 cm over 100 frames): within 3 cm over the 6 frames, a 30 N s push included
    err = np.abs(np.asarray(h.sim_positions) - np.asarray(m.sim_positions)).max(axis=(2, 3))     # (B, F)
    assert err[:, 0].max() < 0.002, err
    assert err.max() < 0.03, err
    # the push moved character B in both (and is counted as an impulse on the hips' collider)
    for out in (h, m):
        dx = np.asarray(out.sim_pose.root_pos)[1, -1, 0] - np.asarray(out.sim_pose.root_pos)[1, 0, 0]
        assert dx > 0.02
    # contact impulses: the solvers split them over touching colliders differently, the totals agree; the
    # 30 N s push on B's hips at frame 1 is counted in both
    th, tm = np.asarray(h.impulses).sum(2), np.asarray(m.impulses).sum(2)          # (B, F, 3)
    # per frame over the first 3 frames (contacts then chatter differently under a random network's targets),
    # and the vertical total over all 6 (the weight is carried in both)
    scale = np.abs(tm).max()
    np.testing.assert_allclose(th[:, :3], tm[:, :3], atol=0.15 * scale)
    np.testing.assert_allclose(th[..., 1].sum(1), tm[..., 1].sum(1), rtol=0.08)
    for t in (th, tm):
        assert np.linalg.norm(t[1, 1, [0, 2]]) > 20.0 and np.linalg.norm(t[0, 1, [0, 2]]) < 10.0   # horizontal


def test_host_loop_refuses_kinematic_only_models():
    with pytest.raises(PompInputError, match="physics on"):
        HostLoop(tiny_models(None, use_dynamics=False), 1)


def test_host_loop_resets_a_character_that_explodes(setup):
    models, _, _ = setup
    host = HostLoop(models, 2)
    keys = jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(2)])
    state = host.init(keys, jnp.array([[0.0, 0.0], [2.0, 0.0]]), jnp.zeros(2))
    ctrl = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[:, 0], stack_controls(list(_controls())))
    state, _ = host.step(state, ctrl)
    host.sims[1].data.qvel[:] = np.nan                     # inject a fault into character B only
    a_before = host.sims[0].data.qpos.copy()
    state, out = host.step(state, ctrl)
    assert np.asarray(out.failed).tolist() == [False, True]
    assert np.all(np.isfinite(host.sims[1].data.qvel)) and np.all(host.sims[1].data.qvel == 0.0)
    assert not np.allclose(host.sims[0].data.qpos, a_before)      # A went on
    assert np.all(np.isfinite(np.asarray(out.sim_positions)))

"""``realtime.HostLoop`` (C MuJoCo around the loop's jitted stages) against the all-MJX ``loop.rollout``, both
with their default target conditioning (start ramp, lift out of the terrain, root velocity tracking), and the
JAX clearance / target velocity against C MuJoCo's (``clearance.clearance``, ``mj_differentiatePos``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dataclasses

import mujoco

from pomp_jax import loop as L
from pomp_jax.controls import joystick_controls, stack_controls, waypoint_controls
from pomp_jax.errors import PompInputError
from pomp_jax.realtime import HostLoop
from pomp_jax.sim.character import build_character
from pomp_jax.sim.clearance import GROUND_CLEARANCE, collider_clearance, lift_qpos, on_ground, target_velocity
from pomp_jax.sim.pd import PDConfig
from pomp_jax.sim.perturb import Pushes
from pomp_jax.sim.pose import Pose, poses_to_qpos_np
from pomp_jax.sim.clearance import clearance
from pomp_jax.sim.step import SimConfig, make_sim
from pomp_jax.sim.terrain import TerrainConfig, make_terrain
from tests.test_loop import FPS, N_GAIT, N_STYLE, _controls, skeleton_m, tiny_models

FRAMES = 20          # the default 0.5 s ramp (15 frames) and 5 frames after it
SINK = 0.06          # m: the tiny network's targets are moved this far down, into the ground


@pytest.fixture(scope="module")
def sim():
    # a residual root force (up to 300 N, a third of the body weight) besides the torque, so the lifted root
    # height and the tracked root velocity of the targets act on the body
    return make_sim(build_character(skeleton_m()),
                    config=SimConfig(fps=FPS, substeps=8, pd=PDConfig(root_torque_limit=1000.0,
                                                                      root_force_limit=300.0)))


@pytest.fixture(scope="module")
def setup(sim):
    # the anchor and clip of the measured parity run (both stages are the loop's own, whatever the options;
    # with the default kinematic anchor a random network amplifies the float32 / float64 differences faster);
    # every other loop option at its default, target conditioning included
    models = tiny_models(sim, anchor="simulated", input_clip=None)
    lay, root = models.config.layout, models.config.root
    y_mean = np.array(models.norm["y_mean"])
    y_mean[lay.y_slices["positions"].start + 3 * root + 1] -= SINK          # the root joint's height
    models = dataclasses.replace(models, norm=dict(models.norm, y_mean=jnp.asarray(y_mean)))
    hips = sim.body_id("Hips")
    pushes = Pushes(jnp.array([[hips], [hips]], jnp.int32), jnp.array([[1], [1]], jnp.int32),
                    jnp.array([[2], [2]], jnp.int32),
                    jnp.array([[[0.0, 0.0, 0.0]], [[30.0 * FPS, 0.0, 0.0]]], jnp.float32), jnp.zeros((2, 1, 3)))
    keys = jnp.stack([jax.random.PRNGKey(10), jax.random.PRNGKey(11)])
    xz, yaw = jnp.array([[0.0, 0.0], [2.0, -1.0]]), jnp.array([0.0, 0.7])
    a = joystick_controls([(FRAMES / FPS, 0.0, 1.0)], FPS, gait=0, n_gait=N_GAIT, n_style=N_STYLE)
    b = waypoint_controls([(0.0, 0.0), (3.0, 3.0)], 0.8, FPS, FRAMES, gait=1, n_gait=N_GAIT, style=0,
                          n_style=N_STYLE)
    controls = jax.tree_util.tree_map(jnp.asarray, stack_controls([a, b]))
    assert models.config.lift_targets and models.config.track_velocity == "root"
    assert models.config.ramp_frames == 15
    _, mjx_out = L.batch_rollout_jit(models, L.batch_init(models, keys, xz, yaw, pushes=pushes), controls)
    host = HostLoop(models, 2)     # its defaults: lift_targets (+ root velocity tracking), ramp_seconds=0.5
    _, host_out = host.rollout(host.init(keys, xz, yaw, pushes=pushes), controls)
    return models, mjx_out, host_out


def test_host_loop_matches_the_mjx_loop(setup):
    """Both loops with their default target conditioning agree. How much each addition matters here was
    measured by switching it off in the host loop only (max joint error over the first 10 frames, A / B):
    all on 0.9 / 0.9 cm; no lift (and no velocity tracking) 2.1 / 3.7 cm and 30 % more vertical impulse; no
    root velocity tracking 2.2 / 3.7 cm; no ramp 1.2 / 1.3 cm already at frame 0."""
    models, m, h = setup
    assert h.sim_positions.shape == m.sim_positions.shape == (2, FRAMES, models.config.layout.num_joints, 3)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(h))
    assert not np.asarray(h.failed).any() and not np.asarray(m.failed).any()
    # same network, same keys: the first frame's target pose is the same pose (the state starts equal)
    np.testing.assert_allclose(np.asarray(h.target_positions[:, 0]), np.asarray(m.target_positions[:, 0]),
                               atol=1e-5)
    # the network's targets are in the ground every frame (so the lift acts every frame; C MuJoCo clearance)
    meta = models.sim.meta
    tq = poses_to_qpos_np(meta.pose_map, np.asarray(m.target.root_pos, np.float64).reshape(-1, 3),
                          np.asarray(m.target.rotations, np.float64).reshape((-1,) + m.target.rotations.shape[-2:]))
    assert clearance(meta.mj_model, tq, meta.collider_geoms).max() < -0.03
    # float64 C MuJoCo vs float32 MJX: joint positions within 2 mm after one frame; the closed loop with a
    # random network then amplifies the difference (the open-loop MJX/C test in test_sim_step allows 2.5 cm
    # over 100 frames): within 2 cm over the first 10 frames (measured 1.4 with the loop's defaults, faded
    # inference window and phase filter; 1.5 without the filter, 0.9 with the held window) and 7 cm over all 20
    # (measured 3.1 with the defaults, 4.8 with the held window), a 30 N s push included
    err = np.abs(np.asarray(h.sim_positions) - np.asarray(m.sim_positions)).max(axis=(2, 3))     # (B, F)
    assert err[:, 0].max() < 0.002, err
    assert err[:, :10].max() < 0.02, err
    assert err.max() < 0.07, err
    # contact impulses: the solvers split them over touching colliders differently, the totals agree; the
    # 30 N s push on B's hips at frame 1 is counted in both
    th, tm = np.asarray(h.impulses).sum(2), np.asarray(m.impulses).sum(2)          # (B, F, 3)
    # per frame over the first 3 frames (contacts then chatter differently under a random network's targets),
    # and the vertical total over all frames (the weight is carried in both, and neither pushes the body into
    # the ground toward an unlifted target: measured within 1 %)
    scale = np.abs(tm).max()
    np.testing.assert_allclose(th[:, :3], tm[:, :3], atol=0.15 * scale)
    np.testing.assert_allclose(th[..., 1].sum(1), tm[..., 1].sum(1), rtol=0.08)
    for t in (th, tm):
        assert np.linalg.norm(t[1, 1, [0, 2]]) > 20.0 and np.linalg.norm(t[0, 1, [0, 2]]) < 10.0   # horizontal


def test_clearance_lift_and_target_velocity_match_c_mujoco(sim):
    """``sim.clearance`` (MJX kinematics, one jitted vmapped call) equals ``clearance.clearance`` (C MuJoCo) on
    random poses on flat ground and on a heightfield to 1e-4 m; the lift, the start placement and the target
    velocity follow CSim / HostLoop (``mj_differentiatePos``)."""
    meta = sim.meta
    pm, mj = meta.pose_map, meta.mj_model
    rng = np.random.default_rng(0)
    n = 8
    rot = rng.standard_normal((n, pm.num_joints, 4))
    rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
    root = np.stack([rng.uniform(-3, 3, n), rng.uniform(0.2, 1.2, n), rng.uniform(-3, 3, n)], -1)
    q = poses_to_qpos_np(pm, root, rot)
    bumps = make_terrain(3, TerrainConfig(kind="bumps", bump_height=0.3))
    flat = make_terrain(0, TerrainConfig(kind="flat"))

    dt = meta.frame_dt
    q2 = poses_to_qpos_np(pm, root[:1] + [[0.02, 0.01, -0.03]],
                          rot[:1] + 0.05 * rng.standard_normal(rot[:1].shape))[0]        # the next set point
    pose = Pose(jnp.asarray(root[0], jnp.float32), jnp.asarray(rot[0], jnp.float32))

    @jax.jit      # one compilation for everything (op by op, MJX kinematics alone takes seconds)
    def run(q, pose, q1, q2):
        one = lambda qq: (collider_clearance(sim, qq, flat), collider_clearance(sim, qq, bumps),  # noqa: E731
                          lift_qpos(sim, qq, bumps))
        tv = {mode: target_velocity(pm, q1, q2, dt, mode) for mode in ("all", "root", "none")}
        return jax.vmap(one)(q), on_ground(sim, pose, None), tv

    qj = jnp.asarray(q, jnp.float32)
    (c_flat, c_bumps, lifted), placed, tv = run(qj, pose, qj[0], jnp.asarray(q2, jnp.float32))
    c_flat, c_bumps, lifted = (np.asarray(v, np.float64) for v in (c_flat, c_bumps, lifted))
    ref_flat = clearance(mj, q, meta.collider_geoms, None)
    ref_bumps = clearance(mj, q, meta.collider_geoms, bumps)
    np.testing.assert_allclose(c_flat, ref_flat, atol=1e-4)
    np.testing.assert_allclose(c_bumps, ref_bumps, atol=1e-4)
    assert (ref_flat < 0).any() and (ref_flat > 0).any()          # poses in and above the ground
    assert np.abs(ref_bumps - ref_flat).max() > 0.05              # the heightfield matters
    # the lift: poses in the ground rise by exactly their penetration, the others stay
    np.testing.assert_allclose(lifted[:, 2] - q[:, 2], np.maximum(0.0, -ref_bumps), atol=1e-4)
    np.testing.assert_allclose(np.delete(lifted, 2, axis=1), np.delete(q, 2, axis=1), atol=1e-6)
    # the start pose: lowest collider GROUND_CLEARANCE above the ground, as HostLoop._on_ground
    qp = poses_to_qpos_np(pm, np.asarray(placed.root_pos, np.float64)[None], np.asarray(rot[:1]))
    np.testing.assert_allclose(clearance(mj, qp, meta.collider_geoms, None), [GROUND_CLEARANCE], atol=1e-4)
    # target velocity of consecutive set points, "root" and "all", against mj_differentiatePos
    ref = np.zeros(mj.nv)
    mujoco.mj_differentiatePos(mj, ref, dt, q[0], q2)
    assert np.abs(ref[6:]).max() > 0.5 and np.abs(ref[:6]).max() > 0.5
    np.testing.assert_allclose(np.asarray(tv["all"]), ref, atol=1e-3)
    ref_root = ref.copy()
    ref_root[2], ref_root[6:] = 0.0, 0.0
    np.testing.assert_allclose(np.asarray(tv["root"]), ref_root, atol=1e-3)
    assert np.all(np.asarray(tv["none"]) == 0.0)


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
    host.cstate.sims[1].data.qvel[:] = np.nan                     # inject a fault into character B only
    a_before = host.cstate.sims[0].data.qpos.copy()
    state, out = host.step(state, ctrl)
    assert np.asarray(out.failed).tolist() == [False, True]
    assert np.all(np.isfinite(host.cstate.sims[1].data.qvel)) and np.all(host.cstate.sims[1].data.qvel == 0.0)
    assert not np.allclose(host.cstate.sims[0].data.qpos, a_before)      # A went on
    assert np.all(np.isfinite(np.asarray(out.sim_positions)))

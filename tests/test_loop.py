"""The POMP closed loop on a tiny random-weight model and the synthetic humanoid (metres) on flat ground.

Compiles are the cost here (MJX: minutes on the loaded 2-core box), so the dynamics tests share ONE jitted
function: a vmap over B = 2 characters of (jacrev of two losses, with the rollout's outputs as aux). It is
called with the batches [A, B], [A, A], [B, B] and [B without its push, B]; a character's outputs in a
mixed batch must equal its outputs in a batch of copies of itself. The ablation test compiles one
no-simulator rollout.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pomp_jax import loop as L
from pomp_jax.controls import joystick_controls, stack_controls, waypoint_controls
from pomp_jax.errors import PompInputError
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.kinematic.model import kinematic_init
from pomp_jax.motion import rotations as R
from pomp_jax.motion.layout import MotionLayout, split
from pomp_jax.motion.synthetic import synthetic_skeleton
from pomp_jax.phase.pae import PAEConfig, pae_init
from pomp_jax.phase.window import phase_variables
from pomp_jax.sim.character import build_character
from pomp_jax.sim.pd import PDConfig
from pomp_jax.sim.perturb import Pushes
from pomp_jax.sim.pose import Pose
from pomp_jax.sim.step import SimConfig, make_sim

FPS = 30.0
F = 6
N_GAIT, N_STYLE = 2, 1


def skeleton_m():
    sk = synthetic_skeleton()
    return sk.replace(offsets=np.asarray(sk.offsets) * 0.01,
                      end_sites=tuple((p, tuple(v * 0.01 for v in o)) for p, o in sk.end_sites))


def tiny_models(sim=None, **kw):
    """Random-weight kinematic module and PAE; y normalisation centred on the standing rest pose."""
    sk = skeleton_m()
    nb = len(sim.meta.collider_geoms) if sim is not None else 15
    lay = MotionLayout(num_joints=sk.num_joints, num_colliders=nb, phase_channels=2, trajectory_samples=7,
                       n_gait=N_GAIT, n_style=N_STYLE)
    kcfg = KinematicConfig.from_layout(lay, "small", n_experts=2, gate_hidden=(8,), expert_hidden=16, d_w=16,
                                       den_hidden=16, time_dim=8, n_diffusion=50)
    pcfg = PAEConfig(fps=FPS, window_seconds=1.0, latent_channels=2, trajectory_samples=7, kernel_size=5)
    rest = L.rest_pose(sk, sim.meta.character if sim is not None else None)
    gp = np.asarray(L.world_positions(sk, rest, 0))
    y_mean = np.zeros(lay.d_y, np.float32)
    y_mean[lay.y_slices["positions"]] = (gp - gp[0] * np.array([1.0, 0.0, 1.0])).ravel()
    y_mean[lay.y_slices["rot6d"]] = np.asarray(R.quat_to_sixd(np.asarray(rest.rotations, np.float64))).ravel()
    norm = {"x_mean": np.zeros(lay.d_x, np.float32), "x_std": np.ones(lay.d_x, np.float32),
            "y_mean": y_mean, "y_std": np.full(lay.d_y, 0.05, np.float32)}
    j3 = 3 * sk.num_joints
    stats = {"mean": np.zeros(j3, np.float32), "std": np.ones(j3, np.float32)}
    return L.make_models(kinematic_init(jax.random.PRNGKey(0), kcfg), kcfg, norm, lay, fps=FPS, skeleton=sk,
                         sim=sim, pae_params=pae_init(jax.random.PRNGKey(1), pcfg, j3), pae_cfg=pcfg,
                         pae_stats=stats, **kw)


def _controls():
    a = joystick_controls([(F / FPS, 0.0, 1.0)], FPS, gait=0, n_gait=N_GAIT, n_style=N_STYLE)
    b = waypoint_controls([(0.0, 0.0), (3.0, 3.0)], 0.8, FPS, F, gait=1, n_gait=N_GAIT, style=0,
                          n_style=N_STYLE)
    return a, b


def _take(tree, i):
    return jax.tree_util.tree_map(lambda v: v[i], tree)


def _pair(a, b):
    return jax.tree_util.tree_map(lambda u, v: jnp.stack([u, v]), a, b)


@pytest.fixture(scope="module")
def dyn():
    ch = build_character(skeleton_m())
    sim = make_sim(ch, config=SimConfig(fps=FPS, substeps=8, pd=PDConfig(root_torque_limit=1000.0)))
    models = tiny_models(sim)
    hips = sim.body_id("Hips")

    def push(newtons):
        return Pushes(jnp.array([hips], jnp.int32), jnp.array([1], jnp.int32), jnp.array([2], jnp.int32),
                      jnp.array([[newtons, 0.0, 0.0]], jnp.float32), jnp.zeros((1, 3), jnp.float32))

    s_a = L.init_state(models, jax.random.PRNGKey(10), (0.0, 0.0), 0.0, pushes=push(0.0))
    s_b = L.init_state(models, jax.random.PRNGKey(11), (2.0, -1.0), 0.7, pushes=push(30.0 * FPS))  # 30 N s
    s_b0 = s_b._replace(pushes=push(0.0))
    c_a, c_b = (jax.tree_util.tree_map(jnp.asarray, c) for c in _controls())

    def losses(kin, state, controls):
        _, out = L.rollout(dataclasses.replace(models, kinematic=kin), state, controls)
        w = jnp.linspace(0.5, 1.5, out.sim_positions.size).reshape(out.sim_positions.shape)
        # what the simulator returns (world poses; out.impulses are turned into the loop's root frame, whose
        # yaw is the kinematic module's under the default anchor, so they rightly carry its gradient)
        sim_loss = jnp.sum(w * out.sim_positions) + jnp.sum(out.sim_pose.rotations)
        target_loss = jnp.sum(w * out.target_positions) + jnp.sum(out.target.rotations)
        return jnp.stack([sim_loss, target_loss]), out

    run = jax.jit(jax.vmap(jax.jacrev(losses, has_aux=True), in_axes=(None, 0, 0)))
    res = {name: run(models.kinematic, _pair(s1, s2), _pair(c1, c2)) for name, (s1, s2, c1, c2) in {
        "ab": (s_a, s_b, c_a, c_b), "aa": (s_a, s_a, c_a, c_a), "bb": (s_b, s_b, c_b, c_b),
        "b0b": (s_b0, s_b, c_b, c_b)}.items()}
    return dict(models=models, sim=sim, res=res, controls=(c_a, c_b), states=(s_a, s_b))


def test_batch_equals_single_characters(dyn):
    (_, ab), (_, aa), (_, bb) = dyn["res"]["ab"], dyn["res"]["aa"], dyn["res"]["bb"]
    for name, mixed, alone in (("A", _take(ab, 0), _take(aa, 0)), ("B", _take(ab, 1), _take(bb, 1))):
        for field, u, v in zip(mixed._fields, mixed, alone):
            for p, q in zip(jax.tree_util.tree_leaves(u), jax.tree_util.tree_leaves(v)):
                np.testing.assert_allclose(np.asarray(p), np.asarray(q), atol=1e-5, err_msg=f"{name}.{field}")
    # the two characters really differ (own start, key, controls, labels and push)
    a, b = _take(ab, 0), _take(ab, 1)
    assert np.abs(np.asarray(a.sim_positions) - np.asarray(b.sim_positions)).max() > 0.5
    assert np.asarray(a.x[:, -3:]).tolist()[0] == [1.0, 0.0, 0.0]          # gait A, no style
    assert np.asarray(b.x[:, -3:]).tolist()[0] == [0.0, 1.0, 1.0]          # gait B, style 0


def test_closed_loop_wiring(dyn):
    models = dyn["models"]
    lay = models.config.layout
    _, ab = dyn["res"]["ab"]
    for i in range(2):
        out = _take(ab, i)
        leaves = jax.tree_util.tree_leaves(out)
        assert all(np.all(np.isfinite(np.asarray(v))) for v in leaves)
        assert out.sim_positions.shape == (F, lay.num_joints, 3) and out.phase.shape == (F, lay.x_sizes()["phase_in"])
        assert not np.asarray(out.failed).any()
        xs = split(np.asarray(out.x), lay.x_slices)
        # the phase of the simulated pose, the impulses of the step, the predicted d_i feed the next x
        np.testing.assert_allclose(xs["phase_in"][1:], np.asarray(out.phase)[:-1], atol=1e-6)
        np.testing.assert_allclose(xs["impulses"][1:], np.asarray(out.impulses).reshape(F, -1)[:-1], atol=1e-6)
        np.testing.assert_allclose(xs["root_vel"][1:], np.asarray(out.root_vel)[:-1], atol=1e-6)
        ys = split(np.asarray(out.y), lay.y_slices)
        np.testing.assert_allclose(np.asarray(out.root_vel), ys["root_vel"], atol=1e-6)
        # the fed-back joint positions in the x of frame t+1 are the simulated ones of frame t, root frame
        gp, rp, ry = (np.asarray(v) for v in (out.sim_positions, out.root_pos, out.root_yaw))
        local = L.rotate_y(jnp.asarray(gp - np.stack([rp[:, 0], 0 * rp[:, 0], rp[:, 1]], -1)[:, None]),
                        -jnp.asarray(ry)[:, None])
        np.testing.assert_allclose(xs["positions"][1:], np.asarray(local).reshape(F, -1)[:-1], atol=1e-5)
        # trajectory centre sample: the (estimated) root frame itself
        c = lay.trajectory_samples // 2
        tp = xs["traj_pos"].reshape(F, -1, 2)
        td = xs["traj_dir"].reshape(F, -1, 2)
        np.testing.assert_allclose(tp[:, c], 0.0, atol=1e-6)
        np.testing.assert_allclose(td[:, c], np.tile([0.0, 1.0], (F, 1)), atol=1e-6)
        assert np.all(xs["terrain"] == 0.0)                                 # flat ground
        # the simulated body carries weight: vertical impulse on some collider
        assert np.asarray(out.impulses)[..., 1].sum(-1).min() > 0.0
        # the root frame (anchor="kinematic", the default): the previous one advanced by the predicted d_i
        assert models.config.anchor == "kinematic"
        for t in range(1, F):
            p, a = L.advance_root(jnp.asarray(rp[t - 1]), jnp.asarray(ry[t - 1]), jnp.asarray(ys["root_vel"][t]), FPS)
            np.testing.assert_allclose(rp[t], np.asarray(p), atol=1e-5)
            np.testing.assert_allclose(ry[t], np.asarray(a), atol=1e-5)


def test_push_reaches_only_its_character(dyn):
    (_, b0b), (_, ab) = dyn["res"]["b0b"], dyn["res"]["ab"]
    pushed, unpushed = _take(b0b, 1), _take(b0b, 0)
    dx = np.asarray(pushed.sim_pose.root_pos)[:, 0] - np.asarray(unpushed.sim_pose.root_pos)[:, 0]
    assert abs(dx[0]) < 1e-5                       # identical before the push (frame 1)
    assert dx[-1] > 0.02                           # 30 N s along +x moved the hips
    np.testing.assert_allclose(np.asarray(_take(ab, 1).sim_pose.root_pos), np.asarray(pushed.sim_pose.root_pos),
                               atol=1e-5)
    # the external wrench on the root, every substep of every frame: the push's frame (1) flagged for the pushed
    # character only (a zero push is none); the 1000 N m torque-only residual reports no force
    w, w0 = pushed.wrench, unpushed.wrench
    assert np.asarray(w.force).shape == (F, 8)
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(w.pushed).any(-1)), [1])
    assert np.asarray(w.pushed)[1].all() and not np.asarray(w0.pushed).any()
    assert np.all(np.asarray(w.force) == 0.0) and np.asarray(w.torque).max() > 0.0


def test_gradients_simulator_contributes_exactly_zero(dyn):
    for name in ("ab", "b0b"):
        jac, _ = dyn["res"][name]
        leaves = jax.tree_util.tree_leaves(jac)          # each (B, 2, ...): d[sim_loss, target_loss]/d params
        assert leaves and all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
        assert all(np.all(np.asarray(g)[:, 0] == 0.0) for g in leaves)      # simulated pose: exactly zero
        for b in range(2):
            assert max(float(np.abs(np.asarray(g)[b, 1]).max()) for g in leaves) > 1e-4   # target: nonzero


def test_ablations_kinematic_only_without_phase_module():
    models = tiny_models(None, use_dynamics=False, use_phase_module=False)
    lay = models.config.layout
    c_a, c_b = _controls()
    init = L.batch_init(models, jax.random.split(jax.random.PRNGKey(5), 2), jnp.array([[0.0, 0.0], [1.0, 1.0]]),
                        jnp.array([0.0, 1.0]))
    assert init.sim is None
    _, out = L.batch_rollout_jit(models, init, jax.tree_util.tree_map(jnp.asarray, stack_controls([c_a, c_b])))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(out))
    # no simulator: the target pose is fed back, no impulses
    np.testing.assert_array_equal(np.asarray(out.sim_positions), np.asarray(out.target_positions))
    np.testing.assert_array_equal(np.asarray(out.impulses), 0.0)
    assert out.wrench is None                                             # no simulator, no wrench
    # no phase module: p_i is the kinematic module's own phase output (tau >= 0 exactly; tau < 0 extrapolated
    # with the centre's amplitude |a|: a random network may predict a < 0)
    s, c = lay.trajectory_samples, lay.phase_channels
    pe = np.asarray(out.phase).reshape(2, F, s, c, 2)
    fut = split(np.asarray(out.y), lay.y_slices)["phase_out"].reshape(2, F, lay.future_samples, c, 5)
    np.testing.assert_allclose(pe[:, :, s // 2:], fut[..., :2], atol=1e-6)
    amp = np.linalg.norm(pe, axis=-1)
    np.testing.assert_allclose(amp[:, :, : s // 2], np.broadcast_to(np.abs(fut[:, :, :1, :, 3]), amp[:, :, : s // 2].shape),
                               rtol=1e-4, atol=1e-5)
    # an unbatched run of character A gives what the batch gave it
    _, single = L.rollout_jit(models, _take(init, 0), jax.tree_util.tree_map(jnp.asarray, c_a))
    for u, v in zip(jax.tree_util.tree_leaves(single), jax.tree_util.tree_leaves(_take(out, 0))):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), atol=1e-5)


def test_phase_blend_moves_the_phase_toward_the_predicted_one():
    """``phase_blend`` w: p_i = w PEM + (1 - w) predicted. w = 0 with the module on gives exactly the rollout of
    the module off (the phase is fed back, so every later frame agrees too); w = 1 (default) differs."""
    with pytest.raises(PompInputError, match="phase_blend"):
        L.LoopConfig(layout=MotionLayout(num_joints=3), kinematic=None, fps=FPS, root=0, pairs=(), phase_blend=1.5)
    c_a, _ = _controls()
    controls = jax.tree_util.tree_map(jnp.asarray, c_a)
    phases = {}
    for name, kw in (("off", dict(use_phase_module=False)), ("w0", dict(phase_blend=0.0)), ("w1", {})):
        models = tiny_models(None, use_dynamics=False, **kw)
        init = L.init_state(models, jax.random.PRNGKey(5))
        _, out = L.rollout_jit(models, init, controls)
        phases[name] = np.asarray(out.phase)
    np.testing.assert_allclose(phases["w0"], phases["off"], rtol=1e-5, atol=1e-6)
    assert np.abs(phases["w1"] - phases["off"]).max() > 1e-3


def test_phase_filter_locks_onto_a_steady_phase_and_damps_jitter():
    """``smooth_phase``: a PEM phase that advances exactly by its frequency passes unchanged (the filter's
    prediction is exact), across the +-1/2 cycle wrap; i.i.d. jitter on the shift is damped; the first frame
    is the PEM's own. ``phase_from_params`` rebuilds ``phase_variables``' p from (a, f, s)."""
    with pytest.raises(PompInputError, match="phase_smoothing"):
        L.LoopConfig(layout=MotionLayout(num_joints=3), kinematic=None, fps=FPS, root=0, pairs=(), phase_smoothing=1.0)
    c, n = 3, 120
    a = np.array([0.5, 1.0, 2.0], np.float32)
    f = np.array([1.1, 2.3, 0.7], np.float32)
    t = np.arange(n, dtype=np.float32) / FPS
    s_true = np.mod(0.45 - f[None] * t[:, None] + 0.5, 1.0) - 0.5                  # crosses the wrap
    rng = np.random.default_rng(0)
    for jitter in (0.0, 0.05):
        s_pem = np.mod(s_true + jitter * rng.standard_normal(s_true.shape) + 0.5, 1.0) - 0.5
        prev = np.zeros((c, 3), np.float32)
        got = []
        for i in range(n):
            pem = np.stack([a, f, s_pem[i]], -1).astype(np.float32)
            prev = np.asarray(L.smooth_phase(jnp.asarray(pem), jnp.asarray(prev), jnp.asarray(i == 0), 0.75, FPS))
            got.append(prev)
        got = np.stack(got)
        if jitter == 0.0:
            err = np.mod(got[..., 2] - s_true + 0.5, 1.0) - 0.5
            assert np.abs(err).max() < 1e-4
            np.testing.assert_allclose(got[..., :2], np.broadcast_to(np.stack([a, f], -1), got[..., :2].shape),
                                       rtol=1e-5)
        else:
            np.testing.assert_allclose(got[0, :, 2], s_pem[0], atol=1e-6)
            raw = np.mod(s_pem - s_true + 0.5, 1.0) - 0.5
            err = np.mod(got[..., 2] - s_true + 0.5, 1.0) - 0.5
            assert np.sqrt((err[10:] ** 2).mean()) < 0.6 * np.sqrt((raw[10:] ** 2).mean())
    # p from (a, f, s) is what phase_variables gives from the same window
    pcfg = PAEConfig(fps=FPS, window_seconds=1.0, latent_channels=2, trajectory_samples=7)
    params = pae_init(jax.random.PRNGKey(2), pcfg, 6)
    pv = phase_variables(params, pcfg, jax.random.normal(jax.random.PRNGKey(3), (31, 6)))
    centre = (pcfg.trajectory_samples - 1) // 2
    p = L.phase_from_params(jnp.stack([pv["a"], pv["f"], pv["s"][centre]], -1), pcfg.sample_offsets())
    np.testing.assert_allclose(np.asarray(p), np.asarray(pv["input"]), atol=1e-5)


def test_make_models_checks():
    sk = skeleton_m()
    with pytest.raises(PompInputError, match="needs a Sim"):
        tiny_models(None, use_dynamics=True)
    lay = MotionLayout(num_joints=sk.num_joints, phase_channels=2, trajectory_samples=7)
    kcfg = KinematicConfig.from_layout(MotionLayout(num_joints=3), "small")
    with pytest.raises(PompInputError, match="layout"):
        L.make_models({}, kcfg, {}, lay, fps=FPS, skeleton=sk, use_dynamics=False, use_phase_module=False)
    kcfg = KinematicConfig.from_layout(lay, "small")
    norm = {"x_mean": np.zeros(lay.d_x), "x_std": np.ones(lay.d_x), "y_mean": np.zeros(lay.d_y),
            "y_std": np.ones(lay.d_y)}
    with pytest.raises(PompInputError, match="pae"):
        L.make_models({}, kcfg, norm, lay, fps=FPS, skeleton=sk, use_dynamics=False, use_phase_module=True)
    m = L.make_models({}, kcfg, norm, lay, fps=FPS, skeleton=sk, use_dynamics=False, use_phase_module=False)
    assert m.config.pairs and m.config.history_frames == 15       # 3 past samples 5 frames apart at 30 fps


def test_phase_window_masks_static_columns_and_joints_above_the_root():
    """The inference window is normalised by ``input_std``: +inf (-> exactly 0, the training value) where the
    PAE's training std sat at the floor and for the joints above the root (Bandai's static ``joint_Root``,
    carried along with the root in the loop, had arrived as ~10^5 standard deviations)."""
    sk = skeleton_m()
    j3 = 3 * sk.num_joints
    std = np.linspace(0.5, 2.0, j3).astype(np.float32)
    std[7] = 1e-5                                            # a column that never moved in training
    stats = {"mean": np.full(j3, 0.1, np.float32), "std": std}
    out = L.mask_static_window(stats, sk, root=1)            # joint 0 lies above joint 1
    inp = out["input_std"]
    expect = np.zeros(j3, bool)
    expect[0:3] = True
    expect[7] = True
    np.testing.assert_array_equal(np.isinf(inp), expect)
    np.testing.assert_array_equal(inp[~expect], std[~expect])
    np.testing.assert_array_equal(out["std"], std)           # the decoder's denormalisation is unchanged
    rng = np.random.default_rng(0)
    window = rng.normal(size=(9, j3)).astype(np.float32)
    moved = window.copy()
    moved[:, 0:3] += 1.4                                     # the static parent walking along with the root
    moved[:, 7] += 0.3
    a, b = (window - out["mean"]) / inp, (moved - out["mean"]) / inp
    np.testing.assert_array_equal(a, b)
    assert (a[:, expect] == 0).all() and np.isfinite(a).all()
    # make_models applies it: the synthetic skeleton's root has no parent and no floor column here
    models = tiny_models(None, use_dynamics=False)
    assert np.isfinite(np.asarray(models.pae_stats["input_std"])).all()
    assert models.config.window.mode == "fade"              # the loop's default (docs/phase.md)


def test_initial_pose_faces_yaw_above_the_start_whatever_the_reference_pose():
    """A reference pose taken from a clip keeps that clip's heading and position; the start pose turns the
    heading out and stands right above root_xz."""
    models = tiny_models(None, use_dynamics=False)
    r = models.config.root
    rest = models.rest_pose
    turned = Pose(jnp.asarray(rest.root_pos) + jnp.array([3.0, 0.0, -4.0]),
                    jnp.asarray(rest.rotations).at[r].set(R.quat_mul(R.yaw_to_quat(jnp.asarray(-1.5)),
                                                                       jnp.asarray(rest.rotations)[r])))
    models = dataclasses.replace(models, rest_pose=turned)
    pose = L.initial_pose(models, jnp.array([1.0, 2.0]), 0.3)
    gp = L.world_positions(models.skeleton, pose, r)
    assert abs(float(L.facing_yaw(gp, models.config.pairs)) - 0.3) < 1e-4
    np.testing.assert_allclose(np.asarray(pose.root_pos)[[0, 2]], [1.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(float(pose.root_pos[1]), float(turned.root_pos[1]), atol=1e-6)


def test_input_clip_bounds_normalised_inputs_and_options_are_checked():
    """input_clip: an input far outside the training range (a contact spike) acts as one at the bound."""
    models = tiny_models(None, use_dynamics=False, input_clip=2.0)
    state = L.init_state(models, jax.random.PRNGKey(3))
    c_a, _ = _controls()
    ct = jax.tree_util.tree_map(lambda v: jnp.asarray(v[0]), c_a)
    y = {}
    for name, value in (("spike", 1e4), ("bound", 2.0), ("inside", 0.5)):
        s = state._replace(impulses=jnp.full_like(state.impulses, value))      # x_std = 1, x_mean = 0 here
        y[name] = np.asarray(L.kinematic_stage(models, s, ct).y)
    np.testing.assert_allclose(y["spike"], y["bound"], atol=1e-6)
    assert np.abs(y["inside"] - y["bound"]).max() > 1e-4
    free = tiny_models(None, use_dynamics=False, input_clip=None)
    s = state._replace(impulses=jnp.full_like(state.impulses, 1e4))
    assert np.abs(np.asarray(L.kinematic_stage(free, s, ct).y) - y["spike"]).max() > 1e-3
    for bad in ({"input_clip": 0.0}, {"anchor": "nowhere"}, {"anchor_gain": 1.5}, {"track_velocity": "joints"},
                {"ramp_seconds": -0.1}):
        with pytest.raises(PompInputError, match=next(iter(bad))):
            tiny_models(None, use_dynamics=False, **bad)


def test_anchors_without_a_simulator():
    """Kinematic only, the body is its target: "tracked" is exactly "kinematic", and "simulated" puts the root
    frame on the fed-back root joint."""
    c_a, _ = _controls()
    ctl = jax.tree_util.tree_map(jnp.asarray, c_a)
    outs = {}
    for anchor in ("kinematic", "tracked", "simulated"):
        models = tiny_models(None, use_dynamics=False, anchor=anchor, anchor_gain=0.3)
        _, outs[anchor] = L.rollout_jit(models, L.init_state(models, jax.random.PRNGKey(2)), ctl)
    for u, v in zip(jax.tree_util.tree_leaves(outs["kinematic"]), jax.tree_util.tree_leaves(outs["tracked"])):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), atol=1e-6)
    sim = outs["simulated"]
    np.testing.assert_allclose(np.asarray(sim.root_pos), np.asarray(sim.sim_pose.root_pos)[:, [0, 2]], atol=1e-6)
    assert np.abs(np.asarray(outs["kinematic"].root_pos) - np.asarray(sim.root_pos)).max() > 1e-4


def test_a_uniformly_raised_ground_raises_the_motion_and_changes_nothing_else():
    """The root frame stands on the terrain under the root (the dataset's convention): on ground raised by
    0.4 m everywhere the kinematic loop's inputs are the flat ones and its world motion is the flat one 0.4 m
    higher."""
    from pomp_jax.sim.terrain import Terrain

    raised = Terrain(np.full((41, 41), 0.4), 4.0, 4.0, False)
    runs = {}
    for name, terrain in (("flat", None), ("raised", raised)):
        models = tiny_models(None, use_dynamics=False, terrain=terrain)
        init = L.batch_init(models, jax.random.split(jax.random.PRNGKey(5), 2),
                            jnp.array([[0.0, 0.0], [1.0, 1.0]]), jnp.array([0.0, 1.0]))
        runs[name] = L.batch_rollout_jit(models, init,
                                         jax.tree_util.tree_map(jnp.asarray, stack_controls(list(_controls()))))[1]
    flat, up = runs["flat"], runs["raised"]
    np.testing.assert_allclose(np.asarray(up.x), np.asarray(flat.x), atol=1e-4)
    lift = np.asarray(up.sim_positions) - np.asarray(flat.sim_positions)
    np.testing.assert_allclose(lift[..., 1], 0.4, atol=1e-4)
    np.testing.assert_allclose(lift[..., [0, 2]], 0.0, atol=1e-4)

"""The sampling MPC on MJX (``sim/mpc_mjx.py``, issue 19 item 2): its rollouts are C MuJoCo's (the same plant, set
points and candidates give the same trajectories and costs, within float32), a batch of characters is solved
together with exactly zero external wrench on the root, and one character's bad target or failure leaves the others
untouched. A synthetic 60 fps walk, a tiny planner (4 samples, 3-frame horizon); about 2-4 minutes here, nearly all
of it XLA compiling ``mjx.step`` inside the nested scans."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from pomp_jax.errors import PompInputError
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.sim import mpc, mpc_mjx
from pomp_jax.sim.dataset_sim import choose_reference_clip
from pomp_jax.sim.replayer import ClipReplayer, SimulateConfig
from pomp_jax.sim.sampling import Rollouts, score

FRAMES, FPS, K = 8, 60.0, 4
CFG = mpc.MPCConfig(samples=4, horizon=3)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    root = tmp_path_factory.mktemp("mpc_mjx")
    (root / "src").mkdir()
    write_bvh(root / "src" / "walk_normal_000.bvh",
              synthetic_walk(seconds=1.0, fps=FPS, speed_mps=1.0, name="walk_normal_000"))
    prepare(root / "src", root / "ds", progress=False)
    ds = PreparedDataset(root / "ds")
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    name = ds.clip_names()[0]
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, SimulateConfig(retarget_steps=0))
    t = rep.targets(name, *(a[k][:FRAMES] for k in ("local_rotations", "local_translations", "contacts")))
    return t, np.asarray(t.runner.controller.kp, np.float64), ds


def test_mjx_rollouts_and_costs_are_the_c_planners(clip):
    """The same candidate offsets from the same state: MJX's trajectories match C MuJoCo's to 0.1 mm after 3
    frames (12 substeps), and ``sampling.score`` gives the same costs from either."""
    t, kp, _ = clip
    sp, vref, vc = mpc.references(t.model, t.target_qpos, FPS, K)
    c = mpc.SamplingMPC(t.model, kp, sp, vref, t.target_qpos, t.ref, t.body_ids, 0.5, CFG)
    i = 4
    d = mujoco.MjData(c.model)
    d.qpos[:], d.qvel[:] = t.target_qpos[i - 1], vc[i - 1]
    mujoco.mj_forward(c.model, d)
    U = 0.05 * np.random.default_rng(0).standard_normal((CFG.samples, CFG.horizon * K, len(c.dofs)))
    on_c = c.rollouts(d, U, i, CFG.horizon)

    p = mpc_mjx.make_planner(c.model, t.body_ids, t.geoms, K, 0.5, CFG)
    assert np.array_equal(p.dofs, c.dofs)
    r = mpc_mjx.reference(c.model, p, kp, t.target_qpos, t.ref, FPS)
    target, sp_h, ff_h = mpc_mjx.horizon(r, jnp.asarray(i), CFG.horizon)
    m, dj = mjx.put_model(c.model), mjx.put_data(c.model, d)
    run = jax.jit(jax.vmap(lambda u: mpc_mjx.rollout(p, m, dj, r.kpd, u, sp_h, ff_h)[1]))
    on_mjx = Rollouts(*map(np.asarray, run(jnp.asarray(U, jnp.float32))))
    for f in Rollouts._fields:
        np.testing.assert_allclose(getattr(on_mjx, f), getattr(on_c, f), atol=1e-4, err_msg=f)
    knots = np.zeros((CFG.samples, CFG.knots, len(c.dofs)))
    ref_h = c.horizon_reference(i, CFG.horizon)
    np.testing.assert_allclose(np.asarray(target.body), ref_h.body, atol=1e-5)
    cost_c = score(np, on_c, ref_h, knots, CFG, 0.5, c.fail_mask, False).cost
    cost_j = score(jnp, on_mjx, target, jnp.asarray(knots), CFG, 0.5, p.fail_mask, False).cost
    np.testing.assert_allclose(np.asarray(cost_j), cost_c, rtol=1e-3)


def test_a_batch_is_tracked_with_zero_wrench_and_each_character_on_its_own(clip):
    """B = 2 characters in one jitted call: outputs finite and shaped as ``mpc.track_mpc``'s, the root's external
    wrench exactly 0 in every substep; a second character with non-finite target frames is held and flagged there,
    and the first character's result is bit for bit the one it gets beside a healthy twin (same seed)."""
    t, kp, _ = clip
    healthy = np.stack([t.target_qpos, t.target_qpos])
    broken = healthy.copy()
    broken[1, 3:5] = np.nan
    ref = np.stack([t.ref, t.ref])
    run = lambda q: mpc_mjx.track(t.model, kp, q, ref, t.body_ids, t.geoms, FPS, K, 0.5, CFG,
                                  seeds=[0, 0])
    a, b = run(healthy), run(broken)
    assert a.qpos.shape == (2, FRAMES, t.model.nq) and a.impulses.shape == (2, FRAMES, len(t.geoms), 3)
    assert a.wrench.force.shape == (2, FRAMES - 1, K)
    for out in (a, b):
        assert np.isfinite(out.qpos).all() and np.isfinite(out.impulses).all()
        assert np.all(out.wrench.force == 0.0) and np.all(out.wrench.torque == 0.0)
    assert not a.failed.any(), np.argwhere(a.failed)
    np.testing.assert_array_equal(a.qpos[0], a.qpos[1])           # same seed, same clip: same result
    assert b.failed[1, 3:5].all() and not b.failed[0].any()
    np.testing.assert_array_equal(b.qpos[0], a.qpos[0])
    # the ground carries the character: upward impulse over the frames about m g T (canonical y up)
    mass = float(np.sum(t.model.body_mass))
    share = a.impulses[0, 1:, :, 1].sum() / (mass * 9.81 * (FRAMES - 1) / FPS)
    assert 0.5 < share < 1.5, share


def test_bad_batches_are_clear_errors(clip):
    t, kp, _ = clip
    with pytest.raises(PompInputError, match="target_qpos"):
        mpc_mjx.track(t.model, kp, t.target_qpos, t.ref[None], t.body_ids, t.geoms, FPS, K, 0.5, CFG)
    with pytest.raises(PompInputError, match="seeds"):
        mpc_mjx.track(t.model, kp, t.target_qpos[None], t.ref[None], t.body_ids, t.geoms, FPS, K, 0.5, CFG,
                      seeds=[0, 1])
    with pytest.raises(PompInputError, match="models"):
        mpc_mjx.track([t.model, t.model], kp, t.target_qpos[None], t.ref[None], t.body_ids, t.geoms, FPS, K, 0.5,
                      CFG)
    with pytest.raises(PompInputError, match="ref_world"):
        mpc_mjx.track(t.model, kp, t.target_qpos[None], t.ref[None, :-1], t.body_ids, t.geoms, FPS, K, 0.5, CFG)


def test_pomp_simulate_engine_mjx_replays_with_the_mjx_mpc(clip):
    """``pomp simulate --engine mjx`` (``SimulateConfig.engine``): the stage runs the MJX planner (padded to
    ``MJX_BUCKET`` frames), records the engine in its config and hash, and measures zero external wrench; the C
    engine's hash is the one the MPC replays had before the option (datasets resume); a bad engine, or the MJX
    engine with the PD or an assist, is a clear error."""
    from dataclasses import replace

    from pomp_jax.sim.dataset_sim import simulate_dataset
    from pomp_jax.sim.replayer import SimulateConfig, config_hash
    ds = clip[2]
    cfg = SimulateConfig(retarget_steps=0, engine="mjx", mpc=CFG)
    s = simulate_dataset(ds.path, cfg, progress=False)
    assert s.written == 1 and not s.failed_clips
    stage = PreparedDataset(ds.path).manifest["stages"]["simulate"]
    assert stage["config"]["engine"] == "mjx" and stage["controller"] == "mpc"
    assert stage["external_wrench"]["outside_push"]["share_above"] == 0.0
    assert stage["external_wrench"]["outside_push"]["force_mean"] == 0.0
    assert config_hash(SimulateConfig(), 60.0) == "2b60fb7c14079c63"            # the C engine: unchanged
    assert config_hash(cfg, 60.0) != config_hash(replace(cfg, engine="c"), 60.0)
    for bad in (dict(engine="warp"), dict(engine="mjx", controller="pd"), dict(engine="mjx", root_bound=0.5)):
        with pytest.raises(PompInputError, match="engine") as e:
            SimulateConfig(**bad)
        assert e.value.field == "engine"

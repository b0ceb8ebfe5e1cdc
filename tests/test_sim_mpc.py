"""The replay's sampling MPC (``sim/mpc.py``, ``SimulateConfig.controller = "mpc"``) at root bound 0 on a synthetic
60 fps walk: it keeps the character up where the PD alone falls, with exactly zero external wrench on the root;
the controller field's validation and the config hash. CPU, no retargeting fit: about 20 s here (the MPC's
research defaults, 1.5 s of walk)."""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pytest

from pomp_jax.errors import PompInputError
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.sim.dataset_sim import choose_reference_clip
from pomp_jax.sim.mpc import MPCConfig, spring_model
from pomp_jax.sim.replay import add_simulate_arguments
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer, SimulateConfig, config_hash

FRAMES = 90                        # 1.5 s at 60 fps
BASE = SimulateConfig(retarget_steps=0, root_bound=0.0, fit_feet=True, controller="pd")    # the PD at bound 0


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    root = tmp_path_factory.mktemp("mpc")
    (root / "src").mkdir()
    write_bvh(root / "src" / "walk_normal_000.bvh",
              synthetic_walk(seconds=2.0, fps=60.0, speed_mps=1.0, name="walk_normal_000"))
    prepare(root / "src", root / "ds", progress=False)
    ds = PreparedDataset(root / "ds")
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    name = ds.clip_names()[0]
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    return ds, ref, name, {k: v[:FRAMES] for k, v in a.items()}


def _targets(walk, cfg: SimulateConfig):
    ds, ref, name, a = walk
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, cfg)
    return rep, rep.targets(name, a["local_rotations"], a["local_translations"], a["contacts"])


def test_pd_alone_falls_at_bound_zero(walk):
    rep, t = _targets(walk, BASE)
    _, _, failed, wr = rep.track(t.runner, t.body_ids, t.target_qpos, t.ref)
    assert failed.sum() >= 2, np.flatnonzero(failed)
    assert np.all(wr.force == 0.0) and np.all(wr.torque == 0.0)


def test_mpc_holds_the_character_up_with_zero_root_wrench(walk):
    rep, t = _targets(walk, replace(BASE, controller="mpc"))
    qpos, imp, failed, wr = rep.track_mpc(t)
    assert not failed.any(), np.flatnonzero(failed)
    assert qpos.shape == t.target_qpos.shape and np.isfinite(qpos).all()
    assert imp.shape == (FRAMES, len(t.geoms), 3) and np.isfinite(imp).all()
    # contacts carry the weight: the vertical impulse over the clip is about m g T (y up, canonical)
    weight_impulse = 9.81 * (FRAMES - 1) / 60.0
    mass = float(np.sum(t.model.body_mass))
    assert 0.7 < abs(imp[1:, :, 1].sum()) / (mass * weight_impulse) < 1.3
    # no external wrench on the root's dofs in any physics step: exactly zero
    assert wr.force.shape == (FRAMES - 1, rep.cfg.substeps)
    assert np.all(wr.force == 0.0) and np.all(wr.torque == 0.0) and not wr.pushed.any()


def test_spring_model_is_the_pd(walk):
    """The PD's kp term as MuJoCo's joint stiffness (what the MPC's plant relies on): the same joint torque."""
    import mujoco
    _, t = _targets(walk, BASE)
    ctrl = t.runner.controller
    m = spring_model(t.model, np.asarray(ctrl.kp, np.float64))
    d = mujoco.MjData(m)
    q, q_ref = t.target_qpos[10].copy(), t.target_qpos[20]
    d.qpos[:] = q
    m.qpos_spring[:] = q_ref
    mujoco.mj_forward(m, d)
    zero = np.zeros(m.nv)
    tau = ctrl.torques_np(q, zero, q_ref, None)
    np.testing.assert_allclose(d.qfrc_passive[6:], tau[6:], rtol=1e-9, atol=1e-9)
    assert np.all(d.qfrc_passive[0:6] == 0.0)


def test_bad_controller_is_a_clear_error():
    with pytest.raises(PompInputError, match="controller") as e:
        SimulateConfig(controller="lqr")
    assert e.value.field == "controller"
    with pytest.raises(PompInputError, match="samples"):
        MPCConfig(samples=1)


def test_controller_enters_the_hash_and_the_pd_hash_is_unchanged():
    pd, mpc = ASSISTED_PD, SimulateConfig()
    assert (mpc.controller, mpc.root_bound, mpc.fit_feet) == ("mpc", 0.0, True)     # the default: no external force
    # the assisted PD keeps the hash the default PD replay had before the MPC became the default (commit 4bb2715):
    # datasets replayed then resume with `--controller pd --root-bound 1 --no-fit-feet`
    assert config_hash(pd, 60.0) == "25661b435a4dfc62"
    assert config_hash(pd, 60.0) != config_hash(mpc, 60.0)
    assert config_hash(mpc, 60.0) != config_hash(replace(mpc, mpc=MPCConfig(samples=16)), 60.0)
    # the PD's hash does not see the MPC's parameters (datasets replayed before the option resume)
    assert config_hash(pd, 60.0) == config_hash(replace(pd, mpc=MPCConfig(samples=16)), 60.0)


def test_cli_controller_flag():
    p = argparse.ArgumentParser()
    add_simulate_arguments(p)
    d = p.parse_args(["ds"])
    assert (d.controller, d.root_bound, d.fit_feet) == ("mpc", 0.0, True)
    assert p.parse_args(["ds", "--controller", "pd"]).controller == "pd"
    # the flags the pipeline's perturb stage (and --replay pd) passes are the assisted PD, hash for hash
    from pomp_jax.pipeline import ASSISTED_FLAGS
    from pomp_jax.sim.replay import simulate_config
    assert simulate_config(p.parse_args(["ds", *ASSISTED_FLAGS])) == ASSISTED_PD
    assert simulate_config(d) == SimulateConfig()
    with pytest.raises(SystemExit):
        p.parse_args(["ds", "--controller", "lqr"])


def test_simulate_stage_with_the_mpc_resumes_and_measures_zero_wrench(walk):
    """The dataset stage end to end with a tiny MPC (plumbing, not balance): slots, the stage's record, resume."""
    from pomp_jax.sim.dataset_sim import SLOTS, simulate_dataset
    ds = walk[0]
    cfg = replace(BASE, controller="mpc", mpc=MPCConfig(samples=2, horizon=2))
    s = simulate_dataset(ds.path, cfg, progress=False)
    assert s.written == 1 and not s.failed_clips
    stage = PreparedDataset(ds.path).manifest["stages"]["simulate"]
    assert stage["controller"] == "mpc" and stage["config"]["mpc"]["samples"] == 2 and stage["seconds_per_frame"] > 0
    ew = stage["external_wrench"]["outside_push"]
    assert ew["force_mean"] == 0.0 and ew["torque_mean"] == 0.0 and ew["share_above"] == 0.0
    assert set(SLOTS) <= set(PreparedDataset(ds.path).clip(walk[2]))
    again = simulate_dataset(ds.path, cfg, progress=False)
    assert again.written == 0 and again.skipped == 1
    assert simulate_dataset(ds.path, replace(cfg, mpc=MPCConfig(samples=3, horizon=2)), progress=False).written == 1


def test_set_reference_plans_as_the_clip_slice(walk):
    """``SamplingMPC.set_reference`` (the closed loop's horizon-at-a-time reference, experiments/closed_loop_mpc.py):
    a horizon of the clip set in and planned from row 0 gives the offsets the whole-clip planner gives at that
    frame, to the bit (same seed, same state)."""
    import mujoco
    from pomp_jax.sim.mpc import SamplingMPC, references
    _, t = _targets(walk, BASE)
    ctrl, cfg = t.runner.controller, MPCConfig(samples=6, horizon=5)
    kp = np.asarray(ctrl.kp, np.float64)
    sp, vref, vc = references(t.model, t.target_qpos, 60.0, ctrl.substeps)
    args = (t.body_ids, 0.5, cfg)
    whole = SamplingMPC(t.model, kp, sp, vref, t.target_qpos, t.ref, *args)
    part = SamplingMPC(t.model, kp, sp[:3], vref[:3], t.target_qpos[:3], t.ref[:3], *args)
    i, H = 10, cfg.horizon
    part.set_reference(sp[i:i + H], vref[i:i + H], t.target_qpos[i:i + H], t.ref[i:i + H])
    d = mujoco.MjData(whole.model)
    d.qpos[:], d.qvel[:] = t.target_qpos[i - 1], vc[i - 1]
    mujoco.mj_forward(whole.model, d)
    a = whole.plan(d, i)
    b = part.plan(d, 0)
    np.testing.assert_array_equal(a, b)
    assert whole.last == part.last


def test_relative_scoring_and_failure_mask(walk):
    """``SamplingMPC(relative=True)`` scores the bodies about their root's horizontal position: a reference (its
    bodies and its root) moved 5 m sideways fails every rollout in world scoring but none in relative scoring; ``fail_mask`` all False fails
    none either; ``last`` names the best candidate's first failing frame and body."""
    import mujoco
    from pomp_jax.sim.mpc import SamplingMPC, references
    rep, t = _targets(walk, replace(BASE, controller="mpc"))
    kp = np.asarray(t.runner.controller.kp, np.float64)
    fps, K = float(walk[0].fps), rep.cfg.substeps
    sp, vref, vc = references(t.model, t.target_qpos, fps, K)
    ids = np.asarray(t.body_ids)
    cfg = MPCConfig(samples=4, horizon=6)
    moved = t.ref + np.array([5.0, 0.0, 0.0])                  # canonical x: sideways, not vertical
    tq = t.target_qpos.copy()
    tq[:, 1] += 5.0                                            # the targets' root with it (MuJoCo y = canonical x)

    def plan(**kw):
        ctl = SamplingMPC(t.model, kp, sp, vref, tq, moved, ids, rep.cfg.fail_distance, cfg, **kw)
        d = mujoco.MjData(ctl.model)
        d.qpos[:], d.qvel[:] = t.target_qpos[10], vc[10]
        mujoco.mj_forward(ctl.model, d)
        u = ctl.plan(d, 10)
        assert u.shape[0] == cfg.every and np.isfinite(u).all()
        return ctl.last

    world = plan()
    assert world["failed"] == cfg.samples and world["best_first_failed_frame"] == 0
    assert world["best_failed_body"] in set(ids.tolist())
    rel = plan(relative=True)
    assert rel["failed"] == 0 and rel["best_first_failed_frame"] == -1 and rel["best_failed_body"] is None
    masked = plan(fail_mask=np.zeros(len(ids), bool))
    assert masked["failed"] == 0


def test_the_plant_has_compliant_legs_and_the_pd_keeps_its_gains(walk, monkeypatch):
    """``mpc.plant_pd``: the MPC's runner carries the plant's leg / foot / torso kp (kd follows through critical
    damping); 0 keeps the PD's gain; the PD controller's runner is untouched; a negative gain is refused. (The
    synthetic skeleton has no gain groups, so the replayer's wiring is checked with a plant of halved gains.)"""
    from pomp_jax.sim.mpc import plant_pd
    from pomp_jax.sim.pd import PDConfig
    groups = dict((g, kp) for g, kp, _ in plant_pd(PDConfig(), MPCConfig()).gains)
    assert (groups["leg"], groups["foot"], groups["torso"]) == (MPCConfig.leg_kp, MPCConfig.foot_kp,
                                                                 MPCConfig.torso_kp)
    assert groups["arm"] == dict((g, kp) for g, kp, _ in PDConfig().gains)["arm"]
    kept = dict((g, kp) for g, kp, _ in plant_pd(PDConfig(), MPCConfig(leg_kp=0.0)).gains)
    assert kept["leg"] == dict((g, kp) for g, kp, _ in PDConfig().gains)["leg"]
    with pytest.raises(PompInputError, match="torso_kp"):
        MPCConfig(torso_kp=-1.0)

    _, t_pd = _targets(walk, BASE)
    _, t_mpc = _targets(walk, replace(BASE, controller="mpc"))
    import pomp_jax.sim.replayer as replayer
    monkeypatch.setattr(replayer, "plant_pd", lambda pd, cfg: replace(
        pd, gains=tuple((g, kp / 2, kd) for g, kp, kd in pd.gains)))
    _, t_half = _targets(walk, replace(BASE, controller="mpc"))
    kp_pd, kp_half = (np.asarray(t.runner.controller.kp, np.float64)[6:] for t in (t_pd, t_half))
    assert np.allclose(kp_half, kp_pd / 2)
    assert np.allclose(t_half.model.dof_damping[6:], t_pd.model.dof_damping[6:] / np.sqrt(2))  # kd = 2 sqrt(kp M)
    assert np.allclose(np.asarray(t_mpc.runner.controller.kp)[6:], kp_pd)     # no leg / foot / torso group here


def test_the_closed_loop_keeps_its_assist_on_an_mpc_replayed_dataset():
    """``dataset_sim.closed_loop_root_bound`` (``pomp eval --dynamics``, ``pack_model``): a PD-replayed dataset's
    closed loop runs at the replay's bound (configs from before the controller field included); an MPC-replayed
    one at ``CLOSED_LOOP_ROOT_BOUND``, not at the replay's 0, which its PD cannot stand on."""
    from dataclasses import asdict

    from pomp_jax.sim.dataset_sim import CLOSED_LOOP_ROOT_BOUND, closed_loop_root_bound
    assert closed_loop_root_bound(asdict(replace(ASSISTED_PD, root_bound=0.5))) == 0.5
    assert closed_loop_root_bound({"root_bound": 0.3}) == 0.3                    # before the controller field
    assert closed_loop_root_bound(asdict(SimulateConfig())) == CLOSED_LOOP_ROOT_BOUND == 1.0
    assert closed_loop_root_bound(None) == CLOSED_LOOP_ROOT_BOUND


def test_a_non_finite_target_is_held_flagged_and_leaves_no_nan(walk):
    """Issue 19 item 7 for the replay's MPC: a NaN target frame does not crash the clip nor leave a NaN in its
    outputs; the frames are tracked toward the last finite target and flagged failed (``mpc.hold_finite``); a clip
    with no finite frame is a clear error."""
    from pomp_jax.sim.mpc import hold_finite
    rep, t = _targets(walk, replace(BASE, controller="mpc", mpc=MPCConfig(samples=4, horizon=4)))
    bad = slice(30, 33)
    t.target_qpos[bad] = np.nan
    qpos, imp, failed, wr = rep.track_mpc(t)
    assert failed[bad].all() and np.isfinite(qpos).all() and np.isfinite(imp).all()
    assert np.isfinite(wr.force).all() and np.all(wr.force == 0.0)
    held, flag = hold_finite(np.array([[np.nan, 0.0], [1.0, 2.0], [np.inf, 3.0], [4.0, 5.0]]))
    assert np.array_equal(held, [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [4.0, 5.0]])
    assert flag.tolist() == [True, False, True, False]
    with pytest.raises(PompInputError, match="non-finite"):
        hold_finite(np.full((3, 2), np.nan))


def test_pomp_simulate_defaults_replay_with_the_mpc_and_no_external_force(walk, capsys):
    """``pomp simulate DATASET`` (here with a tiny MPC to stay fast): the stage records the MPC at bound 0 on
    refitted feet and zero external wrench."""
    from pomp_jax.sim.replay import cmd_simulate
    ds = walk[0]
    p = argparse.ArgumentParser()
    add_simulate_arguments(p)
    args = p.parse_args([str(ds.path), "--retarget-steps", "0", "--mpc", "samples=2", "horizon=2", "--no-progress"])
    assert cmd_simulate(args) == 0
    assert "controller mpc" in capsys.readouterr().out
    stage = PreparedDataset(ds.path).manifest["stages"]["simulate"]
    assert (stage["config"]["controller"], stage["config"]["root_bound"], stage["config"]["fit_feet"]) == ("mpc", 0.0,
                                                                                                          True)
    assert stage["external_wrench"]["outside_push"]["share_above"] == 0.0

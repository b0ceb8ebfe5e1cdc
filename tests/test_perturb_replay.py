"""Perturbed replays (issue 8): zero bump = plain tracking, seeds reproduce, a strong push knocks a standing
character down, episodes become dataset clips with state labels, config errors name the field."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from pomp_jax.errors import PompInputError
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.motion.types import Clip
from pomp_jax.sim.dataset_sim import choose_reference_clip, simulate_dataset
from pomp_jax.sim.perturb_dataset import perturb_dataset
from pomp_jax.sim.perturb_replay import (STATES, BumpDistribution, PerturbConfig, PullDistribution,
                                         load_perturb_config, run_episode)
from pomp_jax.sim.replay import add_simulate_arguments, cmd_simulate
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer

FAST = replace(ASSISTED_PD, retarget_steps=0)   # the episodes' PD; the same skeleton: no LM fit (minutes to compile)
BODIES = (("chest", 1.0), ("spine", 1.0))  # the synthetic skeleton's fallback colliders


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("perturb")
    src = root / "src"
    src.mkdir()
    walk = synthetic_walk(seconds=2.0, fps=30.0, speed_mps=1.0, name="walk_normal_000")
    write_bvh(src / "walk_normal_000.bvh", walk)
    # a standing clip: the walk's first frame held for 2 s
    n = walk.num_frames
    stand = Clip(walk.skeleton, np.repeat(walk.rotations[:1], n, 0), np.repeat(walk.translations[:1], n, 0),
                 walk.fps, name="stand_normal_000")
    write_bvh(src / "stand_normal_000.bvh", stand)
    prepare(src, root / "ds", progress=False)
    return root / "ds"


def _targets(dataset, name, sim_cfg=FAST):
    ds = PreparedDataset(dataset)
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, sim_cfg)
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    return rep, rep.targets(name, a["local_rotations"], a["local_translations"], a["contacts"])


def test_a_zero_bump_changes_nothing(dataset):
    rep, t = _targets(dataset, "walk_normal_000")
    cfg = PerturbConfig(bump=BumpDistribution(bodies=BODIES), pull=PullDistribution(probability=0.0))
    ep = run_episode(rep, t, cfg, np.random.default_rng(0), {}, impulse_ns=0.0)
    qpos, imp, failed, _ = rep.track(t.runner, t.body_ids, t.target_qpos, t.ref)
    assert not failed.any() and ep.outcome == "unperturbed"
    np.testing.assert_array_equal(ep.qpos, qpos)
    np.testing.assert_allclose(ep.impulses[1:], imp[1:], atol=1e-9)
    assert (ep.state == -1).all()


def test_a_fixed_seed_reproduces_an_episode_and_another_seed_differs(dataset):
    rep, t = _targets(dataset, "walk_normal_000")
    cfg = PerturbConfig(bump=BumpDistribution(bodies=BODIES, impulse_ns=(50.0, 150.0)), getup=False,
                        max_seconds=3.0)
    a = run_episode(rep, t, cfg, np.random.default_rng([3, 1]), {})
    b = run_episode(rep, t, cfg, np.random.default_rng([3, 1]), {})
    c = run_episode(rep, t, cfg, np.random.default_rng([3, 2]), {})
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert a.record == b.record
    assert a.record["bump"] != c.record["bump"]
    # the bump's impulse is recorded on the collider it hit, like a contact with the object that hit it
    bump = a.record["bump"]
    hit = [i for i, n in enumerate(t.ch.colliders) if n == bump["collider"]][0]
    fr = slice(bump["frame"], bump["frame"] + bump["frames"])
    along = a.impulses[fr, hit] @ np.asarray(bump["direction"])
    assert abs(along.sum() - bump["impulse_ns"]) < 0.05 * bump["impulse_ns"]


def test_a_strong_push_knocks_a_standing_character_down(dataset):
    rep, t = _targets(dataset, "stand_normal_000")
    cfg = PerturbConfig(bump=BumpDistribution(bodies=(("chest", 1.0),), impulse_ns=(250.0, 250.0),
                                              vertical=(0.0, 0.0), time=(0.2, 0.2)),
                        pull=PullDistribution(probability=0.0), getup=False, max_seconds=4.0, free_root_bound=0.0)
    ep = run_episode(rep, t, cfg, np.random.default_rng(0), {})
    stand = np.median(t.target_qpos[:, 2])
    assert ep.outcome == "fell", ep.record
    assert ep.qpos[-1, 2] < cfg.fall_height * stand            # the pelvis ends near the ground
    assert (ep.state == STATES.index("lying")).sum() > 0
    assert ep.state[0] == -1 and (ep.state == STATES.index("bumping")).sum() > 0
    # a small nudge is absorbed: it never falls and ends with the clip
    small = replace(cfg, bump=replace(cfg.bump, impulse_ns=(5.0, 5.0)))
    ep2 = run_episode(rep, t, small, np.random.default_rng(0), {})
    assert ep2.outcome == "recovered" and (ep2.state != STATES.index("lying")).all()
    assert ep2.qpos[:, 2].min() > cfg.fall_height * stand


def test_the_mpc_runs_episodes_with_no_external_wrench(dataset):
    """Perturbed episodes with the sampling MPC (``SimulateConfig.controller`` "mpc", its default planner; about 45 s):
    no assist in any phase, so the external wrench on the root is exactly 0 in every physics step, the push's
    included (the push is the user's force, flagged apart); a strong push knocks the standing character down and a
    nudge does not."""
    mpc = replace(FAST, controller="mpc", root_bound=0.0, fit_feet=False)
    rep, t = _targets(dataset, "stand_normal_000", mpc)
    cfg = PerturbConfig(bump=BumpDistribution(bodies=(("chest", 1.0),), impulse_ns=(250.0, 250.0),
                                              vertical=(0.0, 0.0), time=(0.2, 0.2)),
                        pull=PullDistribution(probability=0.0), getup=False, max_seconds=3.0)
    stand = np.median(t.target_qpos[:, 2])
    for impulse, outcome in ((250.0, "fell"), (5.0, "recovered")):
        ep = run_episode(rep, t, cfg, np.random.default_rng(0), {}, impulse_ns=impulse)
        assert ep.outcome == outcome, (impulse, ep.record)
        assert ep.record["controller"] == "mpc" and ep.record["root_bound"] == 0.0
        ew = ep.record["external_wrench"]
        assert ew["push"]["steps"] == ep.record["bump"]["frames"] * 4 and ew["outside_push"]["steps"] > 0
        for part in ("push", "outside_push"):
            assert ew[part]["force_mean"] == 0.0 and ew[part]["torque_mean"] == 0.0, ew
        assert ep.wrench.force.shape == (len(ep.qpos) - 1, 4) and not ep.failed.any()
        if outcome == "recovered":
            assert ep.qpos[:, 2].min() > cfg.fall_height * stand


def test_episodes_become_dataset_clips_with_state_labels_and_resume(dataset, tmp_path):
    cfg_path = tmp_path / "perturb.json"
    cfg_path.write_text(json.dumps({"seed": 7, "episodes": 2, "contents": ["walk", "stand"], "getup": False,
                                    "max_seconds": 3.0, "bump": {"bodies": [list(b) for b in BODIES],
                                                                 "impulse_ns": [30.0, 300.0]}}))
    p = argparse.ArgumentParser()
    add_simulate_arguments(p)
    args = p.parse_args([str(dataset), "--retarget-steps", "0", "--no-progress", "--controller", "pd", "--root-bound",
                         "1", "--no-fit-feet", "--perturb", str(cfg_path)])
    assert cmd_simulate(args) == 0
    ds = PreparedDataset(dataset)
    added = [n for n, r in ds.manifest["clips"].items() if r.get("origin") == "perturb"]
    assert len(added) == 2 and all(n.startswith("perturb_7_") for n in added)
    assert set(STATES) <= set(ds.vocab["content"])
    stage = ds.manifest["stages"]["perturb"]
    assert stage["episodes_done"] == 2 and sum(stage["outcomes"].values()) == 2
    ew = stage["external_wrench"]                  # the assisted PD's residual, pooled over both episodes' steps
    assert ew["clips"] == 2 and ew["outside_push"]["steps"] > 0 and ew["outside_push"]["force_mean"] > 0.0
    assert ew["steps"] == sum(ds.clip(n)["external_wrench"][1:].shape[0] for n in added) * 4
    for n in added:
        c = ds.clip(n)
        F = ds.manifest["clips"][n]["frames"]
        assert c["positions"].shape[0] == F and c["impulses"].shape[0] == F and c["impulses"].shape[2] == 3
        assert c["state"].shape == (F,) and c["content"].shape == (F,)
        # per-frame content: the state's label where a state is set
        st = c["state"]
        for s_idx, s_name in enumerate(STATES):
            if (st == s_idx).any():
                assert (c["content"][st == s_idx] == ds.vocab["content"].index(s_name)).all()
        assert ds.manifest["clips"][n]["split"] == ds.manifest["clips"][ds.manifest["clips"][n]["base"]]["split"]
    # the kinematic module's pairs read them beside the plain clips, at a configurable share
    from pomp_jax.kinematic.data import PairsConfig, build_pairs, mix_perturbed

    split = ds.manifest["clips"][added[0]]["split"]
    names = ds.clip_names(split)
    _, none = mix_perturbed(ds, names, 0.0)
    _, every = mix_perturbed(ds, names, None)
    assert none["perturbed_frames"] == 0 and every["perturbed_clips"] == sum(
        ds.manifest["clips"][n].get("origin") == "perturb" for n in names)
    simulate_dataset(dataset, FAST, progress=False)          # plain clips need their sim slots for pairs
    pairs = build_pairs(ds, split, PairsConfig(use_phase=False))
    assert pairs.meta["mix"] == every
    # a model without impulse inputs gets none by default (it cannot see what starts their falls), unless asked
    assert PairsConfig(impulses="zeros").perturbed() == 0.0 and PairsConfig().perturbed() is None
    assert PairsConfig(impulses="zeros", perturbed_share=0.5).perturbed() == 0.5
    blind = build_pairs(ds, split, PairsConfig(use_phase=False, impulses="zeros"))
    assert blind.meta["mix"] == none
    bumping = ds.vocab["content"].index("bumping")
    gait = pairs.x[:, pairs.layout.x_slices["gait"]]
    assert gait[:, bumping].sum() > 0                     # bumped frames carry their own gait label
    # resume: nothing redone; the plain replay leaves the perturbed clips alone
    again = perturb_dataset(dataset, load_perturb_config(cfg_path), FAST, progress=False)
    assert again.skipped == 2 and again.written == 0
    s = simulate_dataset(dataset, FAST, progress=False)
    assert s.written + s.skipped == 2


@pytest.mark.parametrize("body,field", [({"episodes": -1}, "episodes"), ({"bump": {"impulse_ns": [5, 1]}},
                                                                         "bump.impulse_ns"),
                                        ({"bump": {"weight": 1}}, "bump.weight"), ({"fall_height": 2.0}, "fall_height"),
                                        ({"pull": {"probability": 1.5}}, "pull.probability")])
def test_config_errors_name_the_field(tmp_path, body, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(body))
    with pytest.raises(PompInputError) as e:
        load_perturb_config(path)
    assert field in str(e.value) and "bad.json" in str(e.value)


def test_unreadable_config_files_name_the_file_and_line(tmp_path):
    """The config readers share ``errors.read_json_object``: a missing file, broken JSON (its line named) and a
    JSON value that is not an object each give a PompInputError naming the file, for both stages' configs."""
    from pomp_jax.sim.terrain_lay import load_terrain_data_config

    bad = tmp_path / "broken.json"
    bad.write_text('{\n  "episodes": 3,\n  oops\n}')
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    for load, what in ((load_perturb_config, "perturbation config"), (load_terrain_data_config, "terrain config")):
        with pytest.raises(PompInputError, match=rf"missing\.json: cannot read {what}"):
            load(tmp_path / "missing.json")
        with pytest.raises(PompInputError, match=r"broken\.json:3: invalid JSON"):
            load(bad)
        with pytest.raises(PompInputError, match=rf"list\.json: expected a JSON object \({what}\)"):
            load(listed)


def test_perturb_sweep_smoke(dataset, tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "perturb_sweep", Path(__file__).resolve().parents[1] / "experiments" / "perturb_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "sweep.json"
    assert mod.main([str(dataset), "--smoke", "--contents", "stand", "walk", "--out", str(out),
                     "--plot", str(tmp_path / "sweep.png")]) == 0
    res = json.loads(out.read_text())
    for shares in res["shares"].values():
        assert abs(sum(shares.values()) - 1.0) < 1e-9
    assert res["shares"]["0.0"]["recovered"] == 1.0           # no bump: nobody falls
    assert res["shares"]["300.0"]["fell"] > 0.0               # 300 N s knocks the synthetic character down
    assert (tmp_path / "sweep.png").stat().st_size > 1000


def test_the_shipped_example_config_is_the_default():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "perturb.json"
    assert load_perturb_config(path) == PerturbConfig()


def test_the_mpc_episodes_refuse_an_assist_they_would_not_apply(dataset):
    """The MPC's episodes run at root bound 0; asking for a bound with the MPC is refused by name, before any
    episode runs."""
    cfg = PerturbConfig(episodes=1, contents=("stand",), split=None)
    with pytest.raises(PompInputError, match="root_bound"):
        perturb_dataset(dataset, cfg, replace(FAST, controller="mpc", root_bound=0.5), progress=False)

"""`pomp simulate`: replay a tiny synthetic prepared dataset through C MuJoCo, slots, resume, numpy PD."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from sim_helpers import tiny_skeleton  # noqa: E402

from pomp_jax.motion.bvh import write_bvh  # noqa: E402
from pomp_jax.motion.dataset import PreparedDataset, prepare  # noqa: E402
from pomp_jax.motion.synthetic import synthetic_walk  # noqa: E402
from pomp_jax.sim.character import build_character  # noqa: E402
from pomp_jax.sim.pose import make_pose_map  # noqa: E402
from pomp_jax.sim.dataset_sim import SLOTS, simulate_dataset, stored_wrench  # noqa: E402
from pomp_jax.sim.wrench import pooled_summary  # noqa: E402
from pomp_jax.sim.replay import add_simulate_arguments, cmd_simulate  # noqa: E402
from pomp_jax.sim.replayer import ASSISTED_PD  # noqa: E402
from pomp_jax.sim.scene import build_model  # noqa: E402
from pomp_jax.sim.step import SimConfig, sim_meta  # noqa: E402

FAST = replace(ASSISTED_PD, retarget_steps=0)   # the PD replay; the same skeleton: no LM fit (minutes to compile)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    src = root / "src"
    src.mkdir()
    for i, speed in enumerate((0.8, 1.2)):
        name = f"walk_normal_{i:03d}"
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=1.5, fps=30.0, speed_mps=speed, name=name))
    prepare(src, root / "ds", progress=False)
    return root / "ds"


@pytest.fixture(scope="module")
def simulated(dataset):
    return simulate_dataset(dataset, FAST, progress=False)


def test_slots_have_the_right_shapes(dataset, simulated):
    ds = PreparedDataset(dataset)
    assert simulated.written == 2 and not simulated.failed_clips
    J = ds.skeleton().num_joints
    for name in ds.clip_names():
        c = ds.clip(name)
        F = c["positions"].shape[0]
        assert set(SLOTS) <= set(c)
        assert c["sim_positions"].shape == (F, J, 3) and c["sim_velocities"].shape == (F, J, 3)
        assert c["impulses"].ndim == 3 and c["impulses"].shape[0] == F and c["impulses"].shape[2] == 3
        assert c["sim_failed"].shape == (F,) and c["sim_failed"].dtype == bool
        assert np.isfinite(c["sim_positions"]).all() and np.isfinite(c["impulses"]).all()
        # the same root-frame convention as prepare's positions: the simulated walk tracks the kinematic one
        err = np.linalg.norm(c["sim_positions"] - c["positions"], axis=-1).mean()
        assert err < 0.1, err
        # feet carry the weight: vertical impulse per frame ~ m g / fps (the residual root force helps a bit)
        rec = ds.manifest["stages"]["simulate"]
        w = rec["character_mass_kg"] * 9.81 / ds.fps
        assert 0.5 * w < c["impulses"][5:, :, 1].sum(-1).mean() < 1.5 * w
    rec = ds.manifest["stages"]["simulate"]
    assert rec["clips_done"] == 2 and set(rec["clips"]) == set(ds.clip_names()) and rec["hash"]
    assert 20 < rec["character_mass_kg"] < 150 and rec["gains"]
    # the external wrench on the root: every physics step of frames 1..F-1 (slot, clip record, stage record)
    K = FAST.substeps
    steps = 0
    for name in ds.clip_names():
        a = ds.clip(name, ["external_wrench"])["external_wrench"]
        F = a.shape[0]
        assert a.shape == (F, K, 3) and np.all(a[0] == 0.0)
        ew = rec["clips"][name]["external_wrench"]
        assert ew["steps"] == (F - 1) * K and ew["push"]["steps"] == 0
        assert ew["outside_push"]["force_mean"] > 0.0                 # the residual (bound 1) carries the walk
        np.testing.assert_allclose(ew["outside_push"]["force_mean"], a[1:, :, 0].mean(), rtol=1e-6)
        steps += ew["steps"]
    st = rec["external_wrench"]
    assert st["steps"] == steps and st["clips"] == 2 and st["clips_without_values"] == 0
    again = pooled_summary(stored_wrench(ds, n) for n in ds.clip_names())        # from the float32 slots
    assert st["push"] == again["push"]                                           # empty: None statistics
    assert st["outside_push"] == pytest.approx(again["outside_push"], rel=1e-6)


def test_resume_skips_done_clips_and_a_new_config_redoes_them(dataset, simulated):
    files = sorted((dataset / "clips").iterdir())
    before = {p.name: p.stat().st_mtime_ns for p in files}
    again = simulate_dataset(dataset, FAST, progress=False)
    assert again.skipped == 2 and again.written == 0
    assert before == {p.name: p.stat().st_mtime_ns for p in files}
    other = simulate_dataset(dataset, replace(FAST, root_bound=0.5), limit=1, progress=False)
    assert other.written == 1 and other.skipped == 0


def test_cli_hooks(dataset, capsys):
    p = argparse.ArgumentParser()
    add_simulate_arguments(p)
    args = p.parse_args([str(dataset), "--limit", "1", "--controller", "pd", "--root-bound", "0.5", "--no-fit-feet",
                          "--retarget-steps", "0", "--no-progress"])
    assert args.workers == 1 and args.root_bound == 0.5
    # the first call simulates the first clip, or skips it when the resume test ran in this worker before
    # (pytest-xdist may send the two tests to different processes, each with its own dataset fixture)
    assert cmd_simulate(args) == 0
    capsys.readouterr()
    assert cmd_simulate(args) == 0
    out = capsys.readouterr().out
    assert "simulated 0 clips" in out and "skipped 1" in out, out


def test_a_pull_relaxes_the_pd_of_its_limb_only():
    """``step.pull_dof_scales``: pulling an end effector scales the PD of the joints up its limb by
    ``pull_gain_scales`` in order and stops at the branching body (no torso or other-limb dof changes, the
    free root never); the controller applies it per dof to the kp and set-point velocity torques
    (its JAX path: tests/test_twins.py)."""
    import mujoco

    from pomp_jax.sim.step import pull_dof_scales

    sk = tiny_skeleton()
    ch = build_character(sk)
    m = build_model(ch)
    pm = make_pose_map(ch, m)
    table = pull_dof_scales(m, (0.0, 0.25, 0.5))
    names = {b: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)}
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, sk.names[-1])     # an end effector (RightToe)
    row = table[hand]
    assert np.all(row[:6] == 1.0)                                    # the free root is never scaled
    changed = sorted({float(v) for v in row if v != 1.0})
    assert changed and changed[0] == 0.0 and set(changed) <= {0.0, 0.25, 0.5}
    # only bodies on the path from the hand up to the first branching body change
    path, a = set(), hand
    while a > 0:
        path.add(a)
        a = int(m.body_parentid[a])
    for b in range(1, m.nbody):
        if m.body_dofnum[b] and b not in path:
            adr = m.body_dofadr[b]
            assert np.all(row[adr:adr + m.body_dofnum[b]] == 1.0), names[b]
    meta, kp, kd = sim_meta(ch, m, SimConfig())
    ctrl = meta.controller(kp, kd)
    rng = np.random.default_rng(2)
    q, t = np.zeros(m.nq), np.zeros(m.nq)
    q[3] = t[3] = 1.0
    for a in pm.ball_qadr:
        q[a:a + 4] = [1.0, 0.0, 0.0, 0.0]
        t[a:a + 4] = rng.normal(size=4)
        t[a:a + 4] /= np.linalg.norm(t[a:a + 4])
    v = rng.normal(size=m.nv)
    full = ctrl.torques_np(q, v, t, v)
    a = ctrl.torques_np(q, v, t, v, 1.0, row)
    assert np.abs(full[6:]).max() > 1.0
    np.testing.assert_allclose(a, full * row, rtol=1e-9, atol=1e-9)


def test_replay_runs_on_the_clips_fitted_terrain(tmp_path):
    """A walk up a 10 % slope: the terrain stage fits the slope patch, `pomp simulate` replays the clip on that
    heightfield (recorded per clip) and tracks it."""
    from pomp_jax.motion.types import Clip
    from pomp_jax.sim.terrain_fit import fit_dataset_terrain

    src = tmp_path / "src"
    src.mkdir()
    # 3 s: on a 2 s walk the slope patch and a boxes patch fit within 0.3 % of each other's score, so float
    # rounding of the foot positions could pick either
    walk = synthetic_walk(seconds=3.0, fps=30.0, speed_mps=1.0, name="walk_normal_000")
    t = np.array(walk.translations, copy=True)
    t[:, 0, 1] += 0.1 * t[:, 0, 2]                 # cm: the root climbs 10 % along +z, the feet with it
    write_bvh(src / "walk_normal_000.bvh", Clip(walk.skeleton, walk.rotations, t, walk.fps, name=walk.name))
    prepare(src, tmp_path / "ds", progress=False)
    ds = PreparedDataset(tmp_path / "ds")
    # prepare's contacts use a height threshold, which a climbing walk defeats: mark slow feet instead
    from pomp_jax.motion.features import foot_joints
    v = ds.clip("walk_normal_000", ["velocities"])["velocities"][:, foot_joints(ds.skeleton())]
    ds.write_arrays("walk_normal_000", {"contacts": (np.linalg.norm(v[..., [0, 2]], axis=-1) < 0.3).astype(np.float32)})
    fits = fit_dataset_terrain(tmp_path / "ds", progress=False)
    assert fits["walk_normal_000"]["kind"] == "slope", fits
    s = simulate_dataset(tmp_path / "ds", FAST, progress=False)
    assert s.written == 1 and not s.failed_clips
    rec = PreparedDataset(tmp_path / "ds").manifest["stages"]["simulate"]["clips"]["walk_normal_000"]
    assert rec["terrain"].startswith("slope:") and rec["failures"] == 0
    assert rec["mpjpe_mm"] < 80.0, rec
    # resume knows the clip was done on this terrain
    again = simulate_dataset(tmp_path / "ds", FAST, progress=False)
    assert again.skipped == 1


def test_table3_tracking_smoke_writes_the_summary_and_applies_overrides(tmp_path):
    """experiments/table3_tracking.py --smoke (synthetic clips, no retargeting fit): JSON summary per content
    and bound, and a ``--set`` override reaches the replay (held targets track differently)."""
    import importlib
    import json
    import sys
    from pathlib import Path

    exp = Path(__file__).resolve().parents[1] / "experiments"
    if str(exp) not in sys.path:
        sys.path.insert(0, str(exp))
    t3 = importlib.import_module("table3_tracking")
    out = tmp_path / "t3.json"
    a = t3.main(["--smoke", "--work", str(tmp_path / "w"), "--split", "test", "--all-of", "walk",
                 "--per-content", "0", "--bounds", "1", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["smoke"] and saved["set"] == ["retarget_steps=0"]
    walk = [g for g in saved["summary"] if g["content"] == "walk"]
    assert len(walk) == 1 and walk[0]["frames"] > 0 and walk[0]["mpjpe_mm"] > 0
    assert 0.0 <= walk[0]["frame_success"] <= 1.0 and "| walk | 1 |" in saved["table"]
    ew = walk[0]["external_wrench"]                       # over every physics step of the group's replays
    assert ew["steps"] == sum(r["external_wrench"]["steps"] for r in saved["rows"] if r["content"] == "walk") > 0
    b = t3.main(["--smoke", "--work", str(tmp_path / "w"), "--split", "test", "--all-of", "walk",
                 "--per-content", "0", "--bounds", "1", "--set", "interpolate_targets=false"])
    assert b["set"] == ["retarget_steps=0", "interpolate_targets=false"]
    assert b["rows"][0]["mpjpe_mm"] != a["rows"][0]["mpjpe_mm"]
    with pytest.raises(SystemExit, match="FIELD=VALUE"):
        t3.simulate_overrides(["no_such_field=1"])

"""``pomp demo`` on a tiny UNTRAINED model folder (``bundle.write_random_bundle``, synthetic humanoid).

The end-to-end run uses ``--kinematic-only`` (no MJX compile, which costs minutes on the 2-core CI box);
it still goes through the model folder, the terrain, the controls, the chunked ahead-of-time-compiled
rollout, the BVH, the video and the metrics JSON. The physics path of the same code is what
``docs/usage.md`` (Demo) ran and measured.
"""

from __future__ import annotations

import json
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pomp_jax.bundle import load_bundle, write_random_bundle
from pomp_jax.cli import main
from pomp_jax.demo import DEFAULT_MODEL, DemoOptions, demo_controls, make_demo_terrain, path_controls
from pomp_jax.errors import PompInputError
from pomp_jax.motion.bvh import read_bvh
from pomp_jax.motion.synthetic import synthetic_skeleton

FPS = 30.0


def skeleton_m():
    sk = synthetic_skeleton()
    return sk.replace(offsets=np.asarray(sk.offsets) * 0.01,
                      end_sites=tuple((p, tuple(v * 0.01 for v in o)) for p, o in sk.end_sites))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("model")
    return write_random_bundle(path, skeleton_m(), fps=FPS, phase_channels=2, trajectory_samples=7,
                               pae_window_seconds=1.0, n_gait=2, substeps=8, vocab={"content": ["run", "walk"]},
                               kinematic_changes=dict(n_experts=2, gate_hidden=(8,), expert_hidden=16, d_w=16,
                                                      den_hidden=16, time_dim=8, n_diffusion=50))


def test_model_folder_round_trip(tiny):
    b = load_bundle(tiny)
    sk = skeleton_m()
    assert b.skeleton.names == sk.names and b.pae is not None and b.substeps == 8 and b.fps() == FPS
    assert b.ground_offset == 0.0                     # written without a replay: the dataset's ground is the floor
    np.testing.assert_allclose(b.skeleton.offsets, sk.offsets, atol=1e-6)
    np.testing.assert_allclose(np.abs(b.ref_rotations[:, 0]), 1.0, atol=1e-9)      # identity reference pose
    assert b.label_index("content", "walk") == 1 and b.label_index("content", "run") == 0
    assert "UNTRAINED" in b.source["note"]
    m = b.models(None, use_dynamics=False)
    assert m.sim is None and m.config.layout.n_gait == 2 and m.config.fps == FPS and m.pae is not None
    # kinematic only, the characters still start in the character's standing reference pose
    ch = b.character()
    np.testing.assert_allclose(np.asarray(m.rest_pose.root_pos), ch.ref_root_pos, atol=1e-6)
    np.testing.assert_allclose(np.asarray(m.rest_pose.rotations), ch.ref_rotations, atol=1e-6)


def test_model_folder_errors(tmp_path, tiny):
    with pytest.raises(PompInputError, match="model folder not found"):
        load_bundle(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PompInputError, match="no kinematic checkpoint"):
        load_bundle(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.json").write_text('{"format": "something else"}')
    with pytest.raises(PompInputError, match="format"):
        load_bundle(bad)
    (bad / "model.json").write_text(json.dumps({"format": "pomp-model", "sim": {"ground_offset": "high"}}))
    for name in ("kinematic.npz", "skeleton.bvh"):
        (bad / name).write_bytes((tiny / name).read_bytes())
    with pytest.raises(PompInputError, match="ground_offset"):
        load_bundle(bad)
    (bad / "model.json").write_text(json.dumps({"format": "pomp-model", "sim": {"ground_offset": 0.04}}))
    assert load_bundle(bad).ground_offset == 0.04
    (bad / "model.json").write_text("{not json")
    with pytest.raises(PompInputError, match="not valid JSON"):
        load_bundle(bad)


def test_shipped_default_model_runs_the_demo(tmp_path):
    """The main job on the model shipped in the package: it loads, says where it came from, and a short
    ``pomp demo`` with C MuJoCo physics walks the character forward without a simulator reset."""
    b = load_bundle(DEFAULT_MODEL)
    assert b.pae is not None and b.source.get("command", "").startswith("pomp pipeline")
    assert "Bandai" in b.source.get("data", "") and b.label_index("content", "walk") is not None
    out = tmp_path / "demo"
    assert main(["demo", "--frames", "90", "--video", "none", "--out", str(out), "--no-compile-cache"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["physics_backend"] == "mujoco" and m["frames"] == 90
    assert m["command"].startswith("pomp demo --frames 90") and set(m["code"]) == {"commit", "dirty", "version"}
    assert m["per_character"][0]["failed_frames"] == 0
    assert m["mean"]["distance_travelled_m"] > 0.5            # 1.5 s of walking at 1.3 m/s asked for
    ew = m["external_wrench"]               # every physics step of the 90 frames; the push's 0.1 s of frames apart
    k, n = ew["steps"] // 90, round(0.1 * m["fps"])
    assert ew["steps"] == 90 * k and k >= 1 and ew["push"]["steps"] == n * k
    assert ew["outside_push"]["steps"] == (90 - n) * k
    for part in ("outside_push", "push"):  # the default controller (the MPC): no force on the root but contacts
        assert ew[part]["force_mean"] == 0.0 and ew[part]["torque_mean"] == 0.0 and ew[part]["share_above"] == 0.0
    assert m["controller"] == "mpc" and m["root_bound"] == 0.0 and m["mpc"]["relative"] is True


def test_path_controls_walk_then_run(tiny):
    b = load_bundle(tiny)
    m = b.models(None, use_dynamics=False)
    lay = m.config.layout
    opts = DemoOptions(model=tiny, frames=90, path=((0.0, 0.0), (0.0, 2.0), (2.0, 2.0)), walk_speed=1.0,
                       run_speed=3.0, run_from=0.5, characters=2, spacing=1.5, controller="pd")
    offsets = np.array([[-0.75, 0.0], [0.75, 0.0]])
    c = demo_controls(opts, lay, FPS, b, offsets)
    assert c.velocity.shape == (2, 90, 2) and c.gait.shape == (2, 90, 2)
    speed = np.linalg.norm(c.velocity[0], axis=-1)
    np.testing.assert_allclose(speed[:45], 1.0, atol=1e-6)           # walk 45 frames = 1.5 m (first segment)
    np.testing.assert_allclose(c.facing[0, :45], np.tile([0.0, 1.0], (45, 1)), atol=1e-6)
    # running: 2.5 m left at 0.1 m per frame: 5 frames along +z, 20 along +x, then stop
    np.testing.assert_allclose(speed[45:70], 3.0, atol=1e-6)
    np.testing.assert_allclose(c.facing[0, 50:70], np.tile([1.0, 0.0], (20, 1)), atol=1e-6)
    np.testing.assert_allclose(speed[70:], 0.0)
    assert (c.gait[:, :45, 1] == 1).all() and (c.gait[:, 45:, 0] == 1).all()       # walk label, then run
    np.testing.assert_array_equal(c.velocity[0], c.velocity[1])                   # same path, shifted
    with pytest.raises(PompInputError, match="coincide"):
        path_controls([(1.0, 1.0), (1.0, 1.0)], np.ones(3), FPS, np.zeros((3, 0)), np.zeros((3, 0)))
    ter = make_demo_terrain(DemoOptions(model=tiny, terrain="bumps", path=((0, 0), (0, 9))), offsets)
    assert ter is not None and ter.half_x >= 11.0


def test_demo_controls_carry_a_style_label():
    """The shipped model was trained with a style one-hot on every frame: the demo sets "normal" (as
    ``experiments/scenarios.py``), never the all-zero vector; an unknown style is refused by name."""
    b = load_bundle(DEFAULT_MODEL)
    lay = b.models(None, use_dynamics=False).config.layout
    offsets = np.zeros((1, 2))
    c = demo_controls(DemoOptions(frames=20), lay, b.fps(), b, offsets)
    j = b.vocab["style"].index("normal")
    assert (c.style[0, :, j] == 1).all() and c.style.sum() == 20
    c = demo_controls(DemoOptions(frames=20, style="active"), lay, b.fps(), b, offsets)
    assert (c.style[0, :, b.vocab["style"].index("active")] == 1).all()
    with pytest.raises(PompInputError, match="style 'sleepy'"):
        demo_controls(DemoOptions(frames=20, style="sleepy"), lay, b.fps(), b, offsets)


def test_demo_action_sets_its_content_label_and_speed_for_its_window():
    """``--action NAME``: NAME's content one-hot (and ``action_speed``) replace the walk for ``action_seconds``
    from ``action_frame``; a content the model does not know, or a window outside the run, is refused by name."""
    b = load_bundle(DEFAULT_MODEL)
    lay = b.models(None, use_dynamics=False).config.layout
    fps, offsets = b.fps(), np.zeros((1, 2))
    opts = DemoOptions(frames=120, action="walk-turn-left", action_frame=30, action_seconds=0.5)
    assert opts.action_window(fps) == (30, 30 + int(round(0.5 * fps)))
    c = demo_controls(opts, lay, fps, b, offsets)
    a0, a1 = opts.action_window(fps)
    turn, walk = b.label_index("content", "walk-turn-left"), b.label_index("content", "walk")
    assert (c.gait[0, a0:a1, turn] == 1).all() and c.gait[0, a0:a1].sum() == a1 - a0
    assert (c.gait[0, :a0, walk] == 1).all() and (c.gait[0, a1:60, walk] == 1).all()
    np.testing.assert_allclose(np.linalg.norm(c.velocity[0, a0:a1], axis=-1), 0.0)     # in place by default
    np.testing.assert_allclose(np.linalg.norm(c.velocity[0, a1:60], axis=-1), opts.walk_speed, atol=1e-5)
    with pytest.raises(PompInputError, match="action 'moonwalk'"):
        demo_controls(DemoOptions(frames=20, action="moonwalk"), lay, fps, b, offsets)
    with pytest.raises(PompInputError, match="action_frame"):
        DemoOptions(frames=20, action="walk", action_frame=20)
    assert DemoOptions(frames=20).action_window(fps) is None


def test_demo_cli_passes_the_phase_filter_and_style():
    import argparse

    from pomp_jax.demo_cli import add_demo_arguments, options_from_args

    p = argparse.ArgumentParser()
    add_demo_arguments(p)
    opts = options_from_args(p.parse_args(["--phase-smoothing", "0", "--style", "active", "--no-compile-cache",
                                           "--action", "run", "--action-frame", "10", "--action-speed", "2"]))
    assert (opts.action, opts.action_frame, opts.action_speed) == ("run", 10, 2.0)
    assert opts.loop_fields == {"phase_smoothing": 0.0} and opts.style == "active"
    opts = options_from_args(p.parse_args(["--no-compile-cache"]))
    assert opts.loop_fields == {} and opts.style == "normal"


def test_demo_end_to_end_kinematic_only(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["demo", "--model", str(tiny), "--frames", "10", "--chunk", "4", "--characters", "2",
               "--kinematic-only", "--terrain", "stairs", "--video", "gif", "--renderer", "matplotlib",
               "--width", "64", "--height", "48", "--video-fps", "15", "--seed", "3", "--stills", "2",
               "--compile-cache", str(tmp_path / "cache"), "--out", str(out)])
    assert rc == 0
    assert any((tmp_path / "cache").iterdir())                     # the persistent compilation cache was written
    printed = capsys.readouterr().out
    files = ["demo_0.bvh", "demo_1.bvh", "demo.gif", "metrics.json"]
    for f in files:
        assert (out / f).exists() and str(out / f) in printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["characters"] == 2 and m["frames"] == 10 and m["physics"] is False and m["terrain"] == "stairs"
    assert m["video"]["backend"] == "matplotlib" and m["bump"]["applied"] is False
    assert m["frames_per_second"] > 0 and m["timing_s"]["compile"] > 0
    assert m["external_wrench"] is None and m["per_character"][0]["external_wrench"] is None   # no simulator
    for k in ("foot_skating_mps", "penetration_ratio", "fallen_frames", "collider_penetration_ratio"):
        assert np.isfinite(m["mean"][k])
    assert all(0.0 <= c["collider_penetration_ratio"] <= 1.0 for c in m["per_character"])
    follow = m["path_following"]
    assert len(follow["per_character"]) == 2 and follow["mean"]["path_length_m"] > 10.0
    assert 0.0 <= follow["mean"]["progress_m"] <= follow["mean"]["path_length_m"]
    assert np.isfinite(follow["mean"]["cross_track_mean_m"]) and np.isfinite(follow["mean"]["lag_mean_m"])
    clips = [read_bvh(out / f) for f in files[:2]]
    assert all(c.num_frames == 10 and abs(c.fps - FPS) < 1e-9 for c in clips)
    # the two characters started 1 m apart (side by side) and each followed its own shifted path
    x0 = [float(c.translations[0, 0, 0]) for c in clips]
    assert abs((x0[1] - x0[0]) - 1.0) < 0.2
    from PIL import Image

    with Image.open(out / "demo.gif") as im:
        assert im.n_frames == 5 and im.size == (64, 48)
    for k in range(2):
        with Image.open(out / f"still_{k}.png") as im:
            assert im.size == (64, 48)


def test_demo_one_character_unbatched_path(tiny, tmp_path):
    from pomp_jax.demo import run_demo

    logs = []
    res = run_demo(DemoOptions(model=tiny, out=tmp_path, frames=5, chunk=3, kinematic_only=True, video="none",
                               terrain="flat"), log=logs.append)
    assert [p.name for p in res.bvh] == ["demo.bvh"] and res.video is None
    assert res.arrays["sim_positions"].shape == (1, 5, 19, 3) and res.arrays["failed"].shape == (1, 5)
    assert res.metrics["frames"] == 5 and any("2 chunk(s) of 3 frames" in line for line in logs)
    # the BVH is the simulated (here: fed-back kinematic) motion: FK of the file = the reported joints
    from pomp_jax.motion.skeleton import fk_clip

    np.testing.assert_allclose(fk_clip(read_bvh(res.bvh[0])), res.arrays["sim_positions"][0], atol=1e-4)


def test_demo_with_c_mujoco_physics(tiny, tmp_path):
    """The default physics path: C MuJoCo between the jitted network stages (no MJX compile), on bumps,
    with the push applied; per-frame latency reported."""
    from pomp_jax.demo import run_demo

    logs = []
    res = run_demo(DemoOptions(model=tiny, out=tmp_path, frames=8, bump_frame=2, bump_impulse=30.0,
                               video="none", terrain="bumps", controller="pd"), log=logs.append)
    m = res.metrics
    assert m["physics"] is True and m["physics_backend"] == "mujoco" and m["bump"]["applied"] is True
    assert 0.0 <= m["per_character"][0]["collider_penetration_ratio"] <= 1.0
    assert any("foot colliders" in line for line in logs)
    assert m["frame_ms"]["median"] > 0 and m["frame_ms"]["max"] >= m["frame_ms"]["median"]
    assert any("C MuJoCo" in line for line in logs)
    assert res.arrays["sim_positions"].shape == (1, 8, 19, 3)
    assert np.all(np.isfinite(res.arrays["sim_positions"]))
    # simulated, not the kinematic target: the two differ
    assert np.abs(res.arrays["sim_positions"] - res.arrays["target_positions"]).max() > 1e-3
    assert read_bvh(res.bvh[0]).num_frames == 8
    # the external wrench on the root of every physics step, the push's (frames 2-4) apart; the tiny model's
    # root residual is on, so outside the push it is not zero
    ew = m["external_wrench"]
    k = ew["steps"] // 8
    assert ew["steps"] == 8 * k and ew["push"]["steps"] == 3 * k and ew["outside_push"]["force_mean"] > 0
    assert m["per_character"][0]["external_wrench"] == ew


def test_demo_with_the_mpc_has_no_root_force(tmp_path):
    """``pomp demo --controller mpc`` (``realtime_mpc``) on the shipped model: the MPC tracks the network's targets
    committed a horizon ahead with the root bound at 0, so the external wrench on the root is exactly 0 in every
    physics step, the push's included (the push is the user's force, reported apart); the push reaches the
    character (its impulse on the pushed body's collider); the character walks forward without a fall; the options
    are checked."""
    from pomp_jax.demo import run_demo

    res = run_demo(DemoOptions(out=tmp_path, frames=30, bump_frame=10, bump_impulse=60.0, video="none",
                               terrain="flat", controller="mpc"), log=lambda *_: None)
    m = res.metrics
    assert m["controller"] == "mpc" and m["root_bound"] == 0.0 and m["mpc"]["horizon"] == 24
    ew = m["external_wrench"]
    o, p = ew["outside_push"], ew["push"]
    n = round(0.1 * m["fps"])
    assert o["steps"] > 0 and p["steps"] == n * (ew["steps"] // 30)
    for b in (o, p):
        assert b["force_mean"] == 0.0 and b["torque_mean"] == 0.0 and b["share_above"] == 0.0
    imp = np.abs(res.arrays["impulses"][0]).sum(-1).sum(-1)                 # (F,) N s over the colliders
    assert np.all(imp[10:10 + n] >= 0.9 * 60.0 / n), imp                    # the 60 N s push, frame by frame
    c = m["per_character"][0]
    assert not c["fell"] and c["distance_travelled_m"] > 0.2, c
    for bad in ({"characters": 2}, {"physics": "mjx"}, {"controller": "lqr"}):
        with pytest.raises(PompInputError, match="controller"):
            DemoOptions(**bad)
    DemoOptions(characters=2, kinematic_only=True)      # no simulator: the controller does not apply
    DemoOptions(characters=2, controller="pd")
    with pytest.raises(PompInputError, match="mpc_resync"):
        DemoOptions(mpc_resync=-0.1)


def test_the_closed_loop_mpc_holds_a_character_through_bad_targets(tiny):
    """``sim.mpc_runner.MPCRunner`` (``realtime_mpc.mpc_loop``'s runner) given a NaN target pose and NaN rows in its
    horizon: the frame is flagged failed, the target held at the last one, the state stays finite, no force acts
    on the root, and the next good frame steps as usual."""
    from pomp_jax.realtime_mpc import mpc_loop
    from pomp_jax.sim.pose import Pose

    b = load_bundle(tiny)
    models = replace(b, root_bound=0.0).models(None, use_dynamics=True)
    opts = DemoOptions(model=tiny, frames=6, terrain="flat")
    controls = demo_controls(opts, models.config.layout, FPS, b, np.zeros((1, 2)))
    host = mpc_loop(models, controls)
    host.init(jax.random.PRNGKey(0)[None], jnp.zeros((1, 2)), jnp.zeros((1,)))
    runner, cs = host.runner, host.cstate
    start = cs.poses()
    good = Pose(np.asarray(start.root_pos, np.float64), np.asarray(start.rotations, np.float64))
    runner.future = np.tile(runner.csim.data.qpos, (runner.cfg.horizon, 1))
    _, out = runner.step(cs, good)
    assert not out.failed[0]
    runner.future[3:] = np.nan
    bad = Pose(np.full_like(good.root_pos, np.nan), good.rotations)
    _, out = runner.step(cs, bad)
    assert out.failed[0] and np.isfinite(runner.future).all()
    assert np.isfinite(runner.data.qpos).all() and np.isfinite(runner.csim.data.qpos).all()
    assert np.all(out.wrench.force == 0.0) and np.all(out.wrench.torque == 0.0)
    _, out = runner.step(cs, good)
    assert not out.failed[0] and np.isfinite(np.asarray(out.pose.root_pos)).all()


def test_the_closed_loop_mpc_restarts_its_chain_from_the_simulated_pose(tiny):
    """``mpc_loop(..., resync_distance=M)`` (``pomp demo --mpc-resync M``): when the simulated joints stray more than
    M from the committed target the chain restarts from the simulated pose, at most once per horizon, and still
    holds a whole horizon of committed targets; M = 0 never restarts."""
    from pomp_jax.realtime_mpc import mpc_loop

    b = load_bundle(tiny)
    models = replace(b, root_bound=0.0).models(None, use_dynamics=True)
    frames = 30
    controls = demo_controls(DemoOptions(model=tiny, frames=frames, terrain="flat"), models.config.layout, FPS, b,
                             np.zeros((1, 2)))
    for distance, expect in ((1e-6, [0, 24]), (0.0, [])):
        host = mpc_loop(models, controls, resync_distance=distance)
        state = host.init(jax.random.PRNGKey(0)[None], jnp.zeros((1, 2)), jnp.zeros((1,)))
        for t in range(frames):
            state, out = host.step(state, jax.tree_util.tree_map(lambda a: jnp.asarray(a[:, t]), controls))
            assert len(host.queue) == host.horizon
            assert np.isfinite(np.asarray(out.sim_positions)).all()
        assert host.resyncs == expect

"""`pomp eval` on a tiny synthetic dataset with tiny untrained checkpoints (pomp_jax.eval.smoke): the CLI's
table and JSON, the clip controls, the masking of untrained inputs in loop.load_models, the mocap reference
metrics, and the causal PFNN contact phase. Kinematic only (no MJX compile)."""

from __future__ import annotations

import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import persistent_xla_cache  # noqa: E402

from pomp_jax.errors import PompInputError
from pomp_jax.eval import clips as C
from pomp_jax.eval import rollouts as RO
from pomp_jax.eval.config import EvalConfig
from pomp_jax.eval.generators import PFNNSpec, dataset_character, load_generator
from pomp_jax.eval.scoring import foot_metrics
from pomp_jax.eval.smoke import smoke_dataset, smoke_encoder, smoke_models



@pytest.fixture(scope="module", autouse=True)
def compile_cache(tmp_path_factory):
    """A persistent XLA cache for this module's repeated compiles (its own folder: no test reads another's files)."""
    with persistent_xla_cache(tmp_path_factory.mktemp("xla-cache")):
        yield


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalcli")
    ds = smoke_dataset(root)
    paths = smoke_models(ds, root / "models", ("pomp", "pfnn"))
    enc = smoke_encoder(ds, root / "models" / "fmd_encoder.npz")
    return ds, paths, enc


def test_cli_pfnn_prints_table_and_writes_json(smoke, tmp_path, capsys):
    from pomp_jax.cli import main

    ds, paths, enc = smoke
    out = tmp_path / "eval.json"
    rc = main(["eval", str(paths["pfnn"]), str(ds.path), "--fmd-encoder", str(enc), "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0 and "| pfnn |" in printed and "| mocap (same clips) |" in printed and "ms per frame" in printed
    res = json.loads(out.read_text())
    assert res["model"] == "pfnn" and res["clips"] == len(ds.clip_names("test")) and res["pfnn_phase"] == "contacts"
    assert res["n_params"] > 0 and res["use_dynamics"] is False
    for k in ("fmd", "fmd_mocap", "foot_skating", "penetration", "floating", "root_path_error_m", "runtime_ms"):
        assert np.isfinite(res[k]), k
    assert res["fmd"] >= 0 and res["fmd_windows"] > 0 and 0 <= res["penetration"] <= 1
    assert res["metric_frames"] < res["clips"] * res["frames"]          # warm-up and padding excluded
    # the mocap of the clips stands on the ground: no penetration, and it matches its own distribution best
    assert res["mocap"]["penetration"] == 0.0 and res["fmd_mocap"] < res["fmd"]
    assert not any(k.startswith("_") for k in res)
    assert res["external_wrench"] is None                                # PFNN has no simulator
    assert res["jerk"] > 0 and res["mocap"]["jerk"] > 0 and "| jerk (m/s^3) |" in printed
    rs = res["rollout_setting"]               # the loop's conditioning (clip at 2 std); trained as zeros: masked
    assert (rs["input_conditioning"], rs["input_clip"], rs["impulses_fed"], rs["dynamics"]) == (
        "loop.condition_inputs", 2.0, "masked", False)
    from pomp_jax.checkpoint import file_sha256

    assert res["model_files"]["kinematic"]["sha256"] == file_sha256(paths["pfnn"])
    assert res["model_files"]["fmd_encoder"]["sha256"] == file_sha256(enc) and res["model_files"]["pae"] is None
    assert len(res["code"]["commit"]) == 40 and isinstance(res["code"]["dirty"], bool)


def test_load_models_masks_untrained_inputs_and_clip_controls_follow_the_clip(smoke):
    from pomp_jax import loop as L

    ds, paths, _ = smoke
    models = L.load_models(paths["pomp"], fps=ds.fps, skeleton=ds.skeleton(), use_dynamics=False)
    lay = models.config.layout
    x_std = np.asarray(models.norm["x_std"])
    assert np.isinf(x_std[lay.x_slices["phase_in"]]).all() and np.isinf(x_std[lay.x_slices["impulses"]]).all()
    assert models.config.root == ds.skeleton().index("Hips")      # the data pipeline's root, not joint 0
    # loop.mask_static_inputs: pose columns masked exactly where the training std sat at the floor or the
    # joint is above the root (a static parent of the hips); the others stay as trained
    from pomp_jax.kinematic.io import load_model

    stored = np.asarray(load_model(paths["pomp"])[2]["normalisation"]["x_std"])
    pos = lay.x_slices["positions"]
    expect = stored[pos] <= 1e-2 * (1 + 1e-4)
    parents, above, j = list(ds.skeleton().parents), [], models.config.root
    while parents[j] >= 0:
        j = parents[j]
        above.append(j)
    for a in above:
        expect[3 * a: 3 * a + 3] = True
    np.testing.assert_array_equal(np.isinf(x_std[pos]), expect)
    assert np.isfinite(x_std[pos]).sum() > 0
    np.testing.assert_array_equal(x_std[pos][~expect], stored[pos][~expect])

    cfg = EvalConfig()
    names = C.select_eval_clips(ds, "test", None)
    batch = C.clip_controls(ds, names, None, cfg, lay)
    f = batch.mask.shape[1]
    # integrating the desired velocity over the horizon reproduces the clip's own root path
    hz = int(round(cfg.horizon_s * ds.fps))
    v = np.asarray(batch.controls.velocity)
    pred = batch.root[:, :f - hz] + v[:, :f - hz] * hz / ds.fps
    inside = batch.mask[:, hz:]
    np.testing.assert_allclose(pred[inside], batch.root[:, hz:][inside], atol=1e-4)
    assert batch.controls.gait.sum(-1).min() == 1.0 and batch.controls.style.sum(-1).min() == 1.0
    from dataclasses import replace

    forced = C.clip_controls(ds, names, None, replace(cfg, content=lay.n_gait - 1, style=0), lay)
    gait, style = np.asarray(forced.controls.gait), np.asarray(forced.controls.style)
    assert (gait[..., -1] == 1).all() and gait.sum() == gait[..., 0].size
    assert (style[..., 0] == 1).all() and style.sum() == style[..., 0].size
    np.testing.assert_array_equal(forced.controls.velocity, batch.controls.velocity)
    with pytest.raises(PompInputError, match=f"content={lay.n_gait}"):
        C.clip_controls(ds, names, None, replace(cfg, content=lay.n_gait), lay)
    hips = ds.skeleton().index("Hips")
    np.testing.assert_allclose(batch.world[:, 0, hips, [0, 2]], 0.0, atol=1e-5)   # moved to the origin

    # mocap metrics on the clips (same shapes as the CLI run: compiled once): on the ground, no penetration;
    # sunk 5 cm, every frame has a foot below its standing height by more than 1 cm (planted feet: ~5 cm)
    from pomp_jax.motion.features import foot_joints
    feet = foot_joints(ds.skeleton())
    heel = np.array(["toe" not in ds.skeleton().names[j].lower() for j in feet])
    rest = C.foot_rest_heights(ds, names)
    m = foot_metrics(batch.world, batch.mask, ds.fps, feet, rest, heel)
    assert m["penetration"] == 0.0 and 0 < m["foot_skating"] < 5
    sunk = batch.world.copy()
    sunk[..., 1] -= 0.05
    m2 = foot_metrics(sunk, batch.mask, ds.fps, feet, rest, heel)
    assert m2["penetration"] == 1.0 and 0.01 < m2["penetration_mean_depth_m"] < 0.06
    assert m2["penetration_max_depth_m"] >= 0.05


def test_contact_phase_jumps_at_touch_downs():
    spec = PFNNSpec("contacts", (0, 1), (True, False), (0.0, 0.0))
    ph = RO.PFNNPhase(jnp.zeros(()), jnp.asarray(0.1), jnp.asarray(-1.0), jnp.zeros(()), jnp.zeros(2, bool),
                      jnp.zeros(2))

    class S(NamedTuple):                                    # the fields contact_phase_update reads
        frame: jax.Array
        world_positions: jax.Array

    step = jax.jit(lambda p, s, gp: RO.contact_phase_update(spec, p, s, gp, 30.0))

    up = jnp.array([[0.0, 0.5, 0.0], [0.3, 0.5, 0.0]])     # both feet in the air
    left_down = up.at[0, 1].set(0.0)
    right_down = up.at[1, 1].set(0.0)
    seq = [up, left_down, up, up, up, right_down]
    phis, prev = [], up
    for f, gp in enumerate(seq):
        ph = step(ph, S(jnp.asarray(f, jnp.int32), prev), gp)
        phis.append(float(ph.phi))
        prev = gp
    assert phis[0] == pytest.approx(0.1)                   # advances at the initial rate
    assert phis[1] == pytest.approx(0.0)                   # left touch-down: 0
    assert phis[2] == pytest.approx(0.1)                   # then the old rate (first event sets none)
    assert phis[5] == pytest.approx(np.pi)                 # right touch-down: pi
    assert float(ph.rate) == pytest.approx(np.pi / 4)      # pi over the 4 frames between the events


def test_cli_pomp_with_dynamics_on_the_host_loop(smoke, tmp_path, capsys):
    """``--dynamics`` runs the dynamic module through C MuJoCo (the default ``--physics mujoco``): seconds of
    compile instead of MJX's minutes; the tracking of the target by the simulated body is reported."""
    from pomp_jax.cli import main

    ds, paths, enc = smoke
    out = tmp_path / "eval_dyn.json"
    rc = main(["eval", str(paths["pomp"]), str(ds.path), "--dynamics", "--characters", "2", "--frames", "20",
               "--warmup", "0.1", "--out", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["use_dynamics"] is True and res["clips"] == 2
    assert np.isfinite(res["foot_skating"]) and np.isfinite(res["runtime_ms"])
    assert any("mpjpe" in k or "tracking" in k for k in res), sorted(res)
    ew = res["external_wrench"]           # every physics step of the 2 clips' frames (no push in eval)
    assert ew["push"]["steps"] == 0 and ew["outside_push"]["steps"] == ew["steps"] > 0
    assert ew["outside_push"]["force_mean"] >= 0.0 and 0.0 <= ew["outside_push"]["share_above"] <= 1.0


def test_cli_pomp_with_the_mpc_has_no_external_wrench(smoke, tmp_path):
    """``--dynamics --controller mpc``: the closed loop at root bound 0 (``realtime_mpc.mpc_loop``), one character
    after another; the external wrench on the root is exactly 0 in every physics step, and the rollout setting says
    which controller ran; the MPC needs C MuJoCo."""
    from pomp_jax.cli import main

    ds, paths, enc = smoke
    out = tmp_path / "eval_mpc.json"
    rc = main(["eval", str(paths["pomp"]), str(ds.path), "--dynamics", "--controller", "mpc", "--characters", "2",
               "--frames", "12", "--warmup", "0.1", "--out", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["use_dynamics"] is True and res["clips"] == 2
    ew = res["external_wrench"]
    assert ew["outside_push"]["steps"] == ew["steps"] > 0
    assert ew["outside_push"]["force_mean"] == 0.0 and ew["outside_push"]["torque_mean"] == 0.0
    assert ew["outside_push"]["share_above"] == 0.0
    assert res["rollout_setting"]["controller"] == "mpc"
    with pytest.raises(PompInputError, match="controller"):
        EvalConfig(use_dynamics=True, controller="mpc", physics="mjx")


def test_eval_config_sets_the_loops_phase_filter(smoke):
    """``EvalConfig.phase_smoothing`` (``pomp eval --phase-smoothing``) reaches the loop; None keeps the loop's
    default; out of [0, 1) is refused by name."""
    from pomp_jax import loop as L

    ds, paths, _ = smoke
    with pytest.raises(PompInputError, match="phase_smoothing"):
        EvalConfig(phase_smoothing=1.0)
    default = L.LoopConfig.__dataclass_fields__["phase_smoothing"].default
    for value, expect in ((None, default), (0.0, 0.0), (0.5, 0.5)):
        gen = load_generator(paths["pomp"], ds, EvalConfig(use_dynamics=False, phase_smoothing=value))
        assert gen.models.config.phase_smoothing == expect


def test_kinematic_only_generators_start_in_the_dataset_characters_standing_pose(smoke):
    ds, paths, _ = smoke
    ch = dataset_character(ds)
    for kind in ("pomp", "pfnn"):
        gen = load_generator(paths[kind], ds, EvalConfig(use_dynamics=False))
        np.testing.assert_allclose(np.asarray(gen.models.rest_pose.rotations), ch.ref_rotations, atol=1e-6)
        np.testing.assert_allclose(np.asarray(gen.models.rest_pose.root_pos), ch.ref_root_pos, atol=1e-6)


def test_one_input_conditioning_for_the_loop_and_pfnn(smoke, monkeypatch):
    """PFNN's rollout and the loop's kinematic stage both condition x through ``loop.condition_inputs`` with the
    config's clip (EvalConfig.input_clip, the same for every generator; None: unclipped)."""
    from pomp_jax import loop as L
    from pomp_jax.controls import Controls
    from pomp_jax.loop import step as LS

    ds, paths, _ = smoke
    seen = []
    real = LS.condition_inputs

    def spy(cfg, norm, x):
        seen.append(cfg.input_clip)
        return real(cfg, norm, x)
    monkeypatch.setattr(LS, "condition_inputs", spy)
    monkeypatch.setattr(L, "condition_inputs", spy)
    for clip in (2.0, None):
        cfg = EvalConfig(use_dynamics=False, input_clip=clip)
        for kind in ("pfnn", "pomp"):
            gen = load_generator(paths[kind], ds, cfg)
            assert gen.models.config.input_clip == clip
            m = gen.models
            lay = m.config.layout
            state = L.init_state(m, jax.random.PRNGKey(0))
            c = Controls(jnp.zeros(2), jnp.array([0.0, 1.0]), jnp.zeros(lay.n_gait), jnp.zeros(lay.n_style))
            seen.clear()
            if kind == "pfnn":
                RO.pfnn_step(gen.pfnn, m, (state, RO._pfnn_init_phase(m)), c)
            else:
                L.kinematic_stage(m, state, c)
            assert seen == [clip], (kind, clip)
    x = jnp.array([0.0, 10.0, -10.0, 1.0])
    norm = {"x_mean": jnp.zeros(4), "x_std": jnp.array([1.0, 1.0, 1.0, jnp.inf])}
    cfg2 = load_generator(paths["pfnn"], ds, EvalConfig(use_dynamics=False)).models.config
    np.testing.assert_allclose(real(cfg2, norm, x), [0.0, 2.0, -2.0, 0.0])


def test_impulses_without_a_simulator_follow_the_rollout_setting(smoke, tmp_path):
    """A checkpoint trained on the replay's impulses, rolled out without a simulator: masked (x_std +inf, the
    default) or zeros (the trained statistics) as EvalConfig.kinematic_impulses says, and recorded; trained as
    zeros: always masked. The window mode reaches the loop with a phase module."""
    from pomp_jax import checkpoint
    from pomp_jax.eval.generators import impulse_source, rollout_setting
    from pomp_jax.eval.smoke import smoke_pae
    from pomp_jax.kinematic.io import load_model

    ds, paths, _ = smoke
    assert impulse_source({"pairs": {"impulses": "zeros"}}, True, "zeros") == "masked"
    assert impulse_source({"pairs": {"impulses": "dataset"}}, True, "mask") == "simulator"
    assert impulse_source({"pairs": {"impulses": "dataset"}}, False, "mask") == "masked"
    assert impulse_source({"pairs": {"impulses": "dataset"}}, False, "zeros") == "zeros"
    with pytest.raises(PompInputError, match="kinematic_impulses"):
        EvalConfig(kinematic_impulses="real")
    for kind in ("pfnn", "pomp"):
        params = load_model(paths[kind])[0]
        meta = checkpoint.load_meta(paths[kind])
        meta = dict(meta, pairs=dict(meta["pairs"], impulses="dataset"))
        sl = load_model(paths[kind])[2]["layout"].x_slices["impulses"]
        x_std = list(meta["normalisation"]["x_std"])
        x_std[sl] = [0.5] * (sl.stop - sl.start)              # impulses that varied in training (not at the floor)
        meta["normalisation"] = dict(meta["normalisation"], x_std=x_std)
        ckpt = tmp_path / f"{kind}-replay-impulses.npz"
        checkpoint.save(ckpt, (params,), meta)
        for how, fed in (("mask", "masked"), ("zeros", "zeros")):
            cfg = EvalConfig(use_dynamics=False, kinematic_impulses=how)
            gen = load_generator(ckpt, ds, cfg)
            x_std = np.asarray(gen.models.norm["x_std"])[sl]
            assert gen.impulses_fed == fed and rollout_setting(gen, cfg)["impulses_fed"] == fed
            assert rollout_setting(gen, cfg)["impulses_trained"] == "dataset"
            if fed == "masked":
                assert np.isinf(x_std).all()
            else:
                np.testing.assert_array_equal(x_std, 0.5)
    pae = smoke_pae(ds, tmp_path / "pae.npz", paths["pomp"])
    # without the dynamic module the predicted phase is fed back unless the module is asked for on the output
    gen = load_generator(paths["pomp"], ds, EvalConfig(use_dynamics=False), pae_path=pae)
    assert not gen.models.config.use_phase_module
    assert rollout_setting(gen, EvalConfig())["phase_fed"] == "predicted phase"
    with pytest.raises(PompInputError, match="kinematic_phase"):
        EvalConfig(kinematic_phase="pae")
    for mode in ("fade", "hold"):
        cfg = EvalConfig(use_dynamics=False, window_mode=mode, kinematic_phase="module")
        gen = load_generator(paths["pomp"], ds, cfg, pae_path=pae)
        assert rollout_setting(gen, cfg)["phase_fed"] == "phase module"
        assert gen.models.config.window.mode == mode and rollout_setting(gen, cfg)["window_mode"] == mode

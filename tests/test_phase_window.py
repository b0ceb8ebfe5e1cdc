"""Velocity windows, normalisation statistics, the inference window and the phase variables."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pomp_jax.errors import PompInputError, ShapeError
from pomp_jax.phase import (InferenceWindowConfig, PAEConfig, denormalise, inference_window, normalise,
                            pae_encode, pae_init, phase_variables, velocity_stats, velocity_windows)

from pae_helpers import adam_step


def ramp_clip(frames: int, joints: int) -> np.ndarray:
    """Velocity of frame f, joint j, axis k = 1000 f + 10 j + k: every entry tells where it came from."""
    f, j, k = np.meshgrid(np.arange(frames), np.arange(joints), np.arange(3), indexing="ij")
    return (1000.0 * f + 10.0 * j + k).astype(np.float32)


def test_velocity_windows_layout_and_edge_padding():
    v = ramp_clip(50, 3)
    w = np.asarray(velocity_windows(v, fps=30.0, window_seconds=2.0))
    assert w.shape == (50, 61, 9)
    # centre row of window c is frame c, joint-major then x, y, z
    np.testing.assert_array_equal(w[:, 30], v.reshape(50, 9))
    np.testing.assert_array_equal(w[40, 30 + 5], v[45].reshape(9))
    np.testing.assert_array_equal(w[40, 30 - 7], v[33].reshape(9))
    # edge padding: rows before frame 0 repeat frame 0, rows after the last frame repeat it
    np.testing.assert_array_equal(w[0, :30], np.repeat(v[:1].reshape(1, 9), 30, 0))
    np.testing.assert_array_equal(w[49, 31:], np.repeat(v[-1:].reshape(1, 9), 30, 0))
    np.testing.assert_array_equal(w[2, 28], v[0].reshape(9))
    sub = np.asarray(velocity_windows(v, 30.0, 2.0, frames=[0, 17, 49]))
    np.testing.assert_array_equal(sub, w[[0, 17, 49]])
    assert velocity_windows(v, 60.0, 2.0).shape == (50, 121, 9)
    assert velocity_windows(v, 25.0, 1.0).shape[1] == 2 * round(12.5) + 1   # odd T even at odd counts


def test_velocity_windows_errors():
    with pytest.raises(ShapeError):
        velocity_windows(np.zeros((10, 3)), 30.0)
    with pytest.raises(PompInputError):
        velocity_windows(np.zeros((10, 2, 3)), 30.0, frames=[10])
    with pytest.raises(PompInputError):
        velocity_windows(np.zeros((10, 2, 3)), 0.0)


def test_velocity_stats_and_normalise():
    rng = np.random.default_rng(0)
    a = rng.normal(2.0, 3.0, (400, 2, 3)).astype(np.float32)
    b = rng.normal(2.0, 3.0, (300, 2, 3)).astype(np.float32)
    b[:, 1] = 0.0
    a[:, 1] = 0.0                                         # joint 1 never moves
    st = velocity_stats([a, b])
    assert st["mean"].shape == (6,) and st["std"].shape == (6,)
    allv = np.concatenate([a, b]).reshape(-1, 6)
    np.testing.assert_allclose(st["mean"], allv.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(st["std"][:3], allv.std(0)[:3], rtol=1e-5)
    assert np.all(st["std"][3:] > 0)
    w = velocity_windows(a, 30.0, 1.0)
    n = np.asarray(normalise(w, st))
    assert np.all(np.isfinite(n)) and np.all(n[..., 3:] == 0.0)
    np.testing.assert_allclose(np.asarray(denormalise(n, st)), np.asarray(w), rtol=1e-5, atol=1e-4)
    with pytest.raises(ShapeError):
        velocity_stats([a, np.zeros((5, 3, 3))])


@pytest.mark.parametrize("fps,counts", [(60.0, (61, 20, 40)), (30.0, (31, 10, 20)), (50.0, (51, 17, 33))])
def test_inference_window_counts_and_content(fps, counts):
    cfg = InferenceWindowConfig(fps=fps)
    H, K = cfg.half_frames, cfg.artificial_frames
    assert (H + 1, K, cfg.target_frames) == counts and cfg.num_frames == sum(counts)
    J = 2
    rng = np.random.default_rng(1)
    sim = rng.standard_normal((H + 10, J, 3)).astype(np.float32)
    target_now = rng.standard_normal((J, 3)).astype(np.float32)
    target_future = rng.standard_normal((H + 5, J, 3)).astype(np.float32)
    w = np.asarray(inference_window(cfg, sim, target_now, target_future)).reshape(-1, J, 3)
    assert w.shape == (cfg.num_frames, J, 3)
    np.testing.assert_array_equal(w[:H + 1], sim[-(H + 1):])              # frames i-H .. i simulated
    residual_acc = (sim[-1] - target_now) * fps                            # (v_sim - v_target) / dt
    np.testing.assert_allclose(w[H + 1:H + 1 + K], target_future[:K] + residual_acc / fps, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(w[H + 1 + K:], target_future[K:H])       # frames i+K+1 .. i+H target


def test_inference_window_fade_pad_and_errors():
    cfg = InferenceWindowConfig(fps=30.0, mode="fade")
    H, K = cfg.half_frames, cfg.artificial_frames
    sim = np.ones((5, 1, 3), np.float32)                 # shorter than H + 1: earliest row repeated in front
    tn = np.zeros((1, 3), np.float32)
    tf = np.zeros((H, 1, 3), np.float32)
    w = np.asarray(inference_window(cfg, sim, tn, tf))
    np.testing.assert_array_equal(w[:H + 1], 1.0)
    art = w[H + 1:H + 1 + K, 0]
    np.testing.assert_allclose(art, 1.0 - np.arange(1, K + 1) / (K + 1), rtol=1e-6)   # linear fade of 1.0
    assert np.all(np.diff(art) < 0) and np.all(w[H + 1 + K:] == 0.0)
    with pytest.raises(ShapeError):
        inference_window(cfg, sim, tn, tf[:-1])
    with pytest.raises(ShapeError):
        inference_window(cfg, sim, np.zeros((2, 3)), tf)
    with pytest.raises(ValueError):
        InferenceWindowConfig(fps=30.0, mode="cubic")
    jitted = jax.jit(inference_window, static_argnums=0)(cfg, sim, tn, tf)
    np.testing.assert_allclose(np.asarray(jitted), w, rtol=1e-6, atol=1e-6)
    # a batch of characters with vmap (what the closed loop does)
    batched = jax.vmap(lambda a, b, c: inference_window(cfg, a, b, c))(
        jnp.stack([sim, 2 * sim]), jnp.stack([tn, tn]), jnp.stack([tf, tf]))
    assert batched.shape == (2, cfg.num_frames, 3)
    np.testing.assert_allclose(np.asarray(batched[1, :H + 1]), 2.0, rtol=1e-6)


def test_phase_variables_shapes_and_consistency():
    cfg = PAEConfig.small(30.0)
    J = 3
    params = pae_init(jax.random.PRNGKey(0), cfg, 3 * J)
    x = jnp.asarray(np.random.default_rng(2).standard_normal((4, cfg.num_frames, 3 * J)), jnp.float32)
    pv_jit = jax.jit(phase_variables, static_argnums=1)
    pv = pv_jit(params, cfg, x)
    C, S = cfg.latent_channels, cfg.trajectory_samples
    assert pv["input"].shape == (4, 2 * C * S) == (4, 130)
    assert pv["output"].shape == (4, 5 * C * 7) == (4, 175)
    np.testing.assert_allclose(np.asarray(pv["offsets"]), np.linspace(-1, 1, 13), atol=1e-6)
    enc = jax.jit(pae_encode, static_argnums=1)(params, cfg, x)
    s0 = np.asarray(enc["s"])
    centre = S // 2
    d = (np.asarray(pv["s"][:, centre]) - s0 + 0.5) % 1.0 - 0.5
    np.testing.assert_allclose(d, 0.0, atol=1e-5)                         # centre sample = the window's phase
    # s(tau) = s - f tau
    tau = np.asarray(pv["offsets"])
    f = np.asarray(enc["f"])
    expect = s0[:, None, :] - f[:, None, :] * tau[None, :, None]
    d = (np.asarray(pv["s"]) - expect + 0.5) % 1.0 - 0.5
    np.testing.assert_allclose(d, 0.0, atol=1e-4)
    pe = np.asarray(pv["pe"])
    np.testing.assert_allclose(np.linalg.norm(pe, axis=-1), np.broadcast_to(np.asarray(enc["a"])[:, None], (4, S, C)),
                               rtol=1e-5)
    np.testing.assert_allclose(np.asarray(pv["input"]).reshape(4, S, C, 2), pe, rtol=1e-6)
    out = np.asarray(pv["output"]).reshape(4, 7, C, 5)
    np.testing.assert_allclose(out[..., :2], pe[:, centre:], rtol=1e-6)
    np.testing.assert_allclose(out[..., 2], np.broadcast_to(f[:, None], (4, 7, C)), rtol=1e-6)
    np.testing.assert_allclose(out[..., 3], np.broadcast_to(np.asarray(enc["a"])[:, None], (4, 7, C)), rtol=1e-6)
    np.testing.assert_allclose(out[..., 4], np.broadcast_to(np.asarray(enc["b"])[:, None], (4, 7, C)), rtol=1e-6)
    one = pv_jit(params, cfg, x[1])
    assert one["input"].shape == (130,)
    np.testing.assert_allclose(np.asarray(one["input"]), np.asarray(pv["input"][1]), rtol=1e-4, atol=1e-5)


def _root_frame_velocities(clip) -> np.ndarray:
    """Joint velocities (F, J, 3) in the heading frame of the root joint (numpy FK, finite differences)."""
    from pomp_jax.motion import rotations as R
    from pomp_jax.motion.features import finite_difference, rotate_y

    rot = np.asarray(clip.rotations, np.float64)
    tr = np.asarray(clip.translations, np.float64)
    grot, gpos = np.empty_like(rot), np.empty_like(tr)
    for j, p in enumerate(clip.skeleton.parents):
        if p < 0:
            grot[:, j], gpos[:, j] = rot[:, j], tr[:, j]
        else:
            grot[:, j] = R.quat_mul(grot[:, p], rot[:, j])
            gpos[:, j] = gpos[:, p] + R.quat_rotate(grot[:, p], tr[:, j])
    yaw = R.quat_yaw(grot[:, 0])
    return rotate_y(finite_difference(gpos, clip.fps), -yaw[:, None])


def test_real_walk_windows_overfit(data_root):
    """REAL mocap: CMU walking clip 16_12 (Daz rig, 60 fps; its header's frame time is wrong, so fps is
    given), body joints only (no fingers/eyes), resampled to 30 fps by taking every other frame. A small
    PAE overfits 8 of its windows (loss falls > 10x) and its strongest channel runs at a gait frequency
    (0.5 - 3 Hz: a stride is about 0.9 Hz, a step about 1.8 Hz; this clip's strongest channel takes the
    stride when last measured)."""
    import optax

    from pomp_jax.motion.bvh import read_bvh
    from pomp_jax.phase import make_pae_loss

    clip = read_bvh(data_root / "cmu" / "daz43-60fps" / "16_12_60fps.bvh", fps=60.0)
    keep = [j for j, n in enumerate(clip.skeleton.names)
            if not any(s in n for s in ("Thumb", "Index", "Mid", "Ring", "Pinky", "Eye"))]
    v = _root_frame_velocities(clip)[10::2, keep].astype(np.float32)   # the first frames jump (T-pose)
    fps = 30.0
    cfg = PAEConfig.small(fps)
    stats = velocity_stats(v)
    w = np.asarray(normalise(velocity_windows(v, fps, cfg.window_seconds), stats))
    assert w.shape == (v.shape[0], 61, 3 * len(keep)) and np.all(np.isfinite(w))
    x = jnp.asarray(w[5:95:12][:8])
    params = pae_init(jax.random.PRNGKey(0), cfg, x.shape[-1])
    opt = optax.adam(3e-3)
    step = adam_step(make_pae_loss(cfg), opt)
    state = opt.init(params)
    losses = []
    for _ in range(400):
        params, state, m = step(params, state, {"x": x})
        losses.append(float(m["loss"]))
    assert losses[-1] < losses[0] / 10.0, (losses[0], losses[-1])
    enc = jax.jit(pae_encode, static_argnums=1)(params, cfg, x)
    ch = int(np.argmax(np.asarray(enc["a"]).mean(0)))
    assert 0.5 <= float(np.median(np.asarray(enc["f"])[:, ch])) <= 3.0


class _FakeDataset:
    """Duck-typed stand-in for PreparedDataset: two clips of random velocities at 30 fps."""

    fps = 30.0

    def __init__(self):
        rng = np.random.default_rng(4)
        self.data = {n: {"velocities": rng.standard_normal((f, 3, 3)).astype(np.float32),
                         "sim_velocities": rng.standard_normal((f, 3, 3)).astype(np.float32),
                         "sim_failed": np.arange(f) % 7 == 3}
                     for n, f in (("a", 40), ("b", 25))}

    def clip_names(self, split=None):
        return sorted(self.data)

    def clip(self, name, keys):
        return {k: self.data[name][k] for k in keys}


def test_dataset_glue_model_file_and_clip_features(tmp_path):
    from pomp_jax.phase.data import dataset_source
    from pomp_jax.phase.io import load_model, save_model
    from pomp_jax.phase.window import clip_phase_features

    ds = _FakeDataset()
    cfg = PAEConfig.small(30.0)
    unit = {"mean": np.zeros(9, np.float32), "std": np.ones(9, np.float32)}
    src = dataset_source(ds, cfg, unit, "train", stride=2)           # the windows `pomp train-pae` trains on
    w = src.take(np.arange(len(src)))["x"]
    assert w.shape == (20 + 13, 61, 9)
    np.testing.assert_array_equal(w[:20], velocity_windows(ds.data["a"]["velocities"], 30.0, cfg.window_seconds,
                                                           frames=np.arange(0, 40, 2)))
    np.testing.assert_array_equal(w[20, 30], ds.data["b"]["velocities"][0].reshape(9))   # no crossing
    np.testing.assert_array_equal(w[20, 0], ds.data["b"]["velocities"][0].reshape(9))    # own edge pad
    paired = dataset_source(ds, cfg, unit, "train", 1, {"sim": "sim_velocities", "mocap": "velocities"},
                            drop_failed=True)
    n_ok = sum(int((~d["sim_failed"]).sum()) for d in ds.data.values())
    b = paired.take(np.arange(len(paired)))
    assert len(paired) == n_ok and b["sim"].shape == b["mocap"].shape == (n_ok, 61, 9)

    params = pae_init(jax.random.PRNGKey(3), cfg, 9)
    stats = velocity_stats([d["velocities"] for d in ds.data.values()])
    path = tmp_path / "pae.npz"
    save_model(path, params, cfg, stats, {"note": "test"})
    p2, cfg2, stats2, meta = load_model(path)
    assert cfg2 == cfg and meta["note"] == "test"
    np.testing.assert_allclose(stats2["std"], stats["std"], rtol=1e-6)
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(p2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

    v = ds.data["a"]["velocities"]
    ex = clip_phase_features(params, cfg, stats, v, mode="exact")
    pa = clip_phase_features(params, cfg, stats, v, mode="parameterised")
    assert ex["phase_input"].shape == pa["phase_input"].shape == (40, 130)
    assert ex["phase_output"].shape == pa["phase_output"].shape == (40, 175)
    # both modes agree at the centre sample (tau = 0), which is frame i's own window in both
    c_ex = ex["phase_input"].reshape(40, 13, 5, 2)[:, 6]
    c_pa = pa["phase_input"].reshape(40, 13, 5, 2)[:, 6]
    np.testing.assert_allclose(c_ex, c_pa, rtol=1e-4, atol=1e-5)
    # exact mode: sample k of frame i is the centre sample of frame i + 5 (k - 6) (clamped)
    full = ex["phase_input"].reshape(40, 13, 5, 2)
    np.testing.assert_allclose(full[10, 8], full[20, 6], rtol=1e-6)
    np.testing.assert_allclose(full[0, 0], full[0, 6], rtol=1e-6)

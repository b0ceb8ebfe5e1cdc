"""Periodic autoencoder: shapes, FFT layer, phase continuity, overfitting, aligned-PAE, determinism.

Training tests use SYNTHETIC periodic joint motion (4 joints, every velocity component a 1.2 Hz sinusoid
with its own amplitude and phase, 30 fps), not real mocap: it is fast, and its true frequency is known.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pomp_jax.errors import ShapeError
from pomp_jax.optim import OptimConfig
from pomp_jax.phase import (PAEConfig, fft_parameters, init_aligned, make_align_loss, make_pae_loss,
                            mocap_amplitudes, normalise, pae_apply, pae_decode, pae_encode, pae_init,
                            phase_variables, velocity_stats, velocity_windows)
from pomp_jax.phase.pae import phase_shift
from pomp_jax.training import TrainConfig, fit

from pae_helpers import adam_step

FPS = 30.0
J = 4
FREQ = 1.2

# Jitted once per shape and shared by the tests (eager op-by-op dispatch compiles every primitive separately,
# which is slow on a loaded 2-core machine).
apply_jit = jax.jit(pae_apply, static_argnums=1)
encode_jit = jax.jit(pae_encode, static_argnums=1)
decode_jit = jax.jit(pae_decode, static_argnums=1)


def periodic_clip(frames: int = 200, seed: int = 0, freq: float = FREQ) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    amp = rng.uniform(0.5, 1.5, (J, 3))
    ph = rng.uniform(0.0, 1.0, (J, 3))
    return (amp * np.sin(2 * np.pi * (freq * t[:, None, None] - ph))).astype(np.float32)


@pytest.fixture(scope="module")
def trained():
    """A small PAE trained 300 Adam steps on 47 windows of the periodic clip (about 10 s on 2 cores)."""
    cfg = PAEConfig.small(FPS)
    v = periodic_clip()
    stats = velocity_stats(v)
    windows = np.asarray(normalise(velocity_windows(v, FPS, cfg.window_seconds), stats))
    x = jnp.asarray(windows[30:170:3])
    params = pae_init(jax.random.PRNGKey(0), cfg, 3 * J)
    opt = optax.adam(3e-3)
    step = adam_step(make_pae_loss(cfg), opt)
    init = params
    state = opt.init(params)
    losses = []
    for _ in range(300):
        params, state, m = step(params, state, {"x": x})
        losses.append(float(m["loss"]))
    return {"cfg": cfg, "params": params, "losses": losses, "windows": windows, "stats": stats, "clip": v,
            "init": init, "step": step, "opt": opt, "x": x}


def test_config_frames_and_presets():
    paper = PAEConfig.paper(60.0)
    assert paper.num_frames == 121 and paper.kernel == 121 and paper.latent_channels == 5
    assert paper.mid_channels(93) == 31
    assert PAEConfig(fps=30.0).num_frames == 61
    small = PAEConfig.small(60.0)
    assert small.kernel % 2 == 1 and small.kernel < small.num_frames
    t = paper.times()
    assert t.shape == (121,) and float(t[60]) == 0.0 and math.isclose(float(t[1] - t[0]), 1 / 60, rel_tol=1e-5)
    np.testing.assert_allclose(np.diff(np.asarray(paper.sample_offsets())), 1 / 6, rtol=1e-5)
    with pytest.raises(ValueError):
        PAEConfig(fps=60.0, kernel_size=4)
    with pytest.raises(ValueError):
        PAEConfig(fps=0.0)


def test_shapes_paper_preset():
    cfg = PAEConfig.paper(60.0)
    D = 3 * 31
    params = jax.eval_shape(lambda k: pae_init(k, cfg, D), jax.random.PRNGKey(1))   # no compile: shapes only
    assert params["enc"]["conv1"]["w"].shape == (121, D, 31)
    assert params["phase"]["w"].shape == (5, 121, 2) and params["dec"]["conv2"]["w"].shape == (121, 31, D)
    out = jax.eval_shape(lambda p, x: pae_apply(p, cfg, x), params, jax.ShapeDtypeStruct((2, 121, D), jnp.float32))
    assert out["reconstruction"].shape == (2, 121, D)
    assert out["latent"].shape == (2, 121, 5) and out["signal"].shape == (2, 121, 5)
    for k in ("a", "f", "b", "s"):
        assert out[k].shape == (2, 5)
    assert out["phase_encoding"].shape == (2, 10)
    small = PAEConfig.small(FPS)
    sp = pae_init(jax.random.PRNGKey(1), small, 3 * J)
    single = apply_jit(sp, small, jnp.zeros((small.num_frames, 3 * J)) + 0.1)
    assert single["reconstruction"].shape == (small.num_frames, 3 * J) and single["phase_encoding"].shape == (10,)
    assert np.all(np.isfinite(np.asarray(single["reconstruction"])))
    with pytest.raises(ShapeError):
        pae_apply(sp, small, jnp.zeros((2, small.num_frames - 1, 3 * J)))
    with pytest.raises(ShapeError):
        pae_apply(sp, small, jnp.zeros((2, small.num_frames, 3 * J + 3)))


def test_fft_exact_for_whole_cycles():
    """A sinusoid with a whole number of cycles in the window: f, a, b exact (float32 rounding)."""
    fps, T = 60.0, 121
    t = (np.arange(T) - 60) / fps
    curves, expect = [], []
    for k, amp, off, sh in [(1, 0.7, 0.3, 0.2), (2, 1.5, -0.4, 0.9), (5, 0.2, 0.0, 0.45)]:
        f = k * fps / T
        curves.append(amp * np.sin(2 * np.pi * (f * t - sh)) + off)
        expect.append((f, amp, off))
    freq, amp, off = fft_parameters(jnp.asarray(np.stack(curves, -1), jnp.float32), fps)
    e = np.array(expect)
    np.testing.assert_allclose(np.asarray(freq), e[:, 0], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(amp), e[:, 1], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(off), e[:, 2], atol=1e-5)


def test_fft_recovers_arbitrary_sinusoids():
    """Arbitrary f in [1, 4] Hz, 60 fps, T = 121: spectral leakage biases the power-weighted frequency, so
    |df| < one bin (fps / T = 0.496 Hz) and median |df| < 0.2 Hz; amplitude within 5 %; |db| < 0.15 a."""
    rng = np.random.default_rng(3)
    fps, T = 60.0, 121
    t = (np.arange(T) - 60) / fps
    f = rng.uniform(1.0, 4.0, 16)
    a = rng.uniform(0.2, 2.0, 16)
    b = rng.uniform(-1.0, 1.0, 16)
    s = rng.uniform(0.0, 1.0, 16)
    x = a * np.sin(2 * np.pi * (f * t[:, None] - s)) + b
    freq, amp, off = (np.asarray(v) for v in fft_parameters(jnp.asarray(x, jnp.float32), fps))
    assert np.max(np.abs(freq - f)) < fps / T
    assert np.median(np.abs(freq - f)) < 0.2
    assert np.max(np.abs(amp / a - 1.0)) < 0.05
    assert np.max(np.abs(off - b) / a) < 0.15


def test_fft_gradient_finite_on_constant_channel():
    g = jax.jit(jax.grad(lambda x: jnp.sum(jnp.stack(fft_parameters(x, 60.0)))))(jnp.ones((121, 2)))
    assert np.all(np.isfinite(np.asarray(g)))


def test_phase_head_continuous_on_shifted_sinusoid():
    """atan2 phase of a sliding sinusoid under a random (untrained) head: every step has the same sign
    (wraps removed) and one period of shifts turns the phase exactly once, so nothing jumps backwards or
    skips a turn. (Step sizes vary: a random linear head maps the shift circle to an ellipse.)"""
    cfg = PAEConfig.small(FPS)
    params = pae_init(jax.random.PRNGKey(2), cfg, 3 * J)
    T, f = cfg.num_frames, 1.5
    period = int(round(FPS / f))                                   # 20 frames
    n = np.arange(2 * period + 1)
    t = np.asarray(cfg.times())
    lat = np.sin(2 * np.pi * (f * (t[None, :] + n[:, None] / FPS)))[..., None].repeat(cfg.latent_channels, -1)
    s = np.asarray(phase_shift(params, jnp.asarray(lat, jnp.float32)))  # (steps, C)
    d = np.mod(np.diff(s, axis=0) + 0.5, 1.0) - 0.5
    assert np.all((d > 0).all(0) | (d < 0).all(0))                 # monotone in every channel
    np.testing.assert_allclose(np.abs(d[:period].sum(0)), 1.0, atol=1e-3)   # exactly one turn per period
    assert np.all(np.abs(s) <= 0.5 + 1e-6)


def test_tiny_pae_overfits(trained):
    losses = trained["losses"]
    assert losses[-1] < losses[0] / 10.0, (losses[0], losses[-1])


def test_trained_phase_advances_smoothly_and_extrapolates(trained):
    """On the trained model the dominant channel's phase falls by about f / fps per frame (s(t) = s - f t),
    with no jumps; phase_variables' extrapolated phases match windows really centred at the samples."""
    cfg, params, windows = trained["cfg"], trained["params"], trained["windows"]
    enc = encode_jit(params, cfg, jnp.asarray(windows[30:170]))
    a, f, s = (np.asarray(enc[k]) for k in ("a", "f", "s"))
    ch = int(np.argmax(a.mean(0)))
    assert abs(np.median(f[:, ch]) - FREQ) < 0.15
    d = np.mod(np.diff(s[:, ch]) + 0.5, 1.0) - 0.5
    expect = -FREQ / FPS
    assert np.all(d < 0) and np.all(np.abs(d - expect) < 0.5 * abs(expect)), (d.min(), d.max())
    c = 100
    pv = jax.jit(phase_variables, static_argnums=1)(params, cfg, jnp.asarray(windows[c]))
    for k, tau in enumerate(np.asarray(pv["offsets"])):
        frame = c + int(round(tau * FPS))
        actual = s[frame - 30, ch]
        err = (float(pv["s"][k, ch]) - actual + 0.5) % 1.0 - 0.5
        assert abs(err) < 0.15, (k, tau, err)


def test_decode_matches_apply(trained):
    cfg, params = trained["cfg"], trained["params"]
    x = jnp.asarray(trained["windows"][50:52])
    out = apply_jit(params, cfg, x)
    rec = decode_jit(params, cfg, out["a"], out["f"], out["b"], out["s"])
    np.testing.assert_allclose(np.asarray(rec), np.asarray(out["reconstruction"]), rtol=1e-5, atol=1e-5)
    pe = np.asarray(out["phase_encoding"]).reshape(2, -1, 2)
    np.testing.assert_allclose(np.linalg.norm(pe, axis=-1), np.asarray(out["a"]), rtol=1e-5)


def test_alignment_loss_decreases(trained):
    """Simulated windows = the mocap motion with 0.7x the speed plus a 4-frame lag and noise."""
    cfg, stage1, stats = trained["cfg"], trained["params"], trained["stats"]
    v = trained["clip"]
    rng = np.random.default_rng(5)
    sim = 0.7 * np.roll(v, 4, axis=0) + 0.05 * rng.standard_normal(v.shape).astype(np.float32)
    frames = np.arange(30, 170, 5)
    mocap_w = np.asarray(normalise(velocity_windows(v, FPS, 2.0, frames), stats))
    sim_w = np.asarray(normalise(velocity_windows(sim, FPS, 2.0, frames), stats))
    a_k = mocap_amplitudes(stage1, cfg, mocap_w)
    assert a_k.shape == (len(frames), cfg.latent_channels)
    loss_fn = make_align_loss(cfg, stage1)
    batch = {"sim": jnp.asarray(sim_w), "mocap": jnp.asarray(mocap_w)}
    loss_jit = jax.jit(loss_fn)
    l_pre, aux_pre = loss_jit(stage1, batch)
    np.testing.assert_allclose(float(aux_pre["amplitude"]),
                               np.mean((np.asarray(encode_jit(stage1, cfg, batch["sim"])["a"]) - a_k) ** 2),
                               rtol=1e-4)
    # stage 2 as `pomp train-pae --align` runs it: training.fit (AdamWR, lr raised for a short run) on the
    # aligned-PAE initialised from stage 1, amplitude targets precomputed by the frozen stage-1 encoder
    tcfg = TrainConfig(epochs=60, batch_size=len(frames), progress=False,
                       optim=OptimConfig(lr=2e-3, first_period_epochs=30))
    result = fit(make_align_loss(cfg, None), init_aligned(stage1), {"sim": sim_w, "amp_target": a_k}, tcfg)
    params = result.params
    assert result.global_step == 60 and len(result.history) == 60
    l_post, aux_post = loss_jit(params, batch)
    assert float(l_post) < 0.5 * float(l_pre)
    assert float(aux_post["amplitude"]) < float(aux_pre["amplitude"])
    assert float(aux_post["reconstruction"]) < float(aux_pre["reconstruction"])
    # the frozen stage-1 network is untouched
    same = jax.tree_util.tree_map(lambda a, b: bool(jnp.all(a == b)), stage1, trained["params"])
    assert all(jax.tree_util.tree_leaves(same))


def test_determinism(trained):
    cfg = trained["cfg"]
    p1 = pae_init(jax.random.PRNGKey(0), cfg, 3 * J)
    p2 = pae_init(jax.random.PRNGKey(0), cfg, 3 * J)
    p3 = pae_init(jax.random.PRNGKey(8), cfg, 3 * J)
    leaves = lambda p: np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(p)])
    np.testing.assert_array_equal(leaves(p1), leaves(p2))
    np.testing.assert_array_equal(leaves(p1), leaves(trained["init"]))
    assert not np.array_equal(leaves(p1), leaves(p3))
    step, opt = trained["step"], trained["opt"]
    runs = []
    for _ in range(2):
        p, st = p1, opt.init(p1)
        for _ in range(3):
            p, st, _m = step(p, st, {"x": trained["x"]})
        runs.append(leaves(p))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], leaves(p1))


def test_fit_pae_through_training_loop(trained, tmp_path):
    """Stage 1 as `pomp train-pae` runs it (training.fit on make_pae_loss): trains, validates and writes its
    checkpoint. (Resuming is the training loop's own feature and is tested with it.)"""
    cfg = trained["cfg"]
    x = np.asarray(trained["windows"][30:62:2])                  # 16 windows
    ckpt = tmp_path / "pae.npz"
    tcfg = TrainConfig(epochs=3, batch_size=8, progress=False, optim=OptimConfig(lr=3e-3))
    loss_fn = make_pae_loss(cfg)
    r = fit(loss_fn, trained["init"], {"x": x}, tcfg, val_data={"x": x[:8]}, eval_fn=lambda p, b: loss_fn(p, b)[0],
            checkpoint_path=ckpt)
    assert ckpt.exists() and r.global_step == 6 and len(r.history) == 3
    assert np.isfinite(r.history[-1]["val_loss"])
    assert r.history[-1]["train_loss"] < r.history[0]["train_loss"]


def test_training_step_finite_on_all_zero_windows(trained):
    """A fresh PAE on all-zero windows has a zero latent, where atan2 and the FFT amplitude have no
    derivative; the step must still give finite parameters."""
    p, opt, step = trained["init"], trained["opt"], trained["step"]
    p2, _, m = step(p, opt.init(p), {"x": jnp.zeros_like(trained["x"])})
    assert np.isfinite(float(m["loss"]))
    assert all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree_util.tree_leaves(p2))

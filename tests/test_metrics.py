"""Metrics on hand-made inputs with known answers; batched versions equal loops; sqrtm vs scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import jax
import jax.numpy as jnp

from pomp_jax.errors import PompInputError, ShapeError
from pomp_jax.eval import metrics as M
from pomp_jax.eval.report import format_value, markdown_table


def _random_spd(rng, d, scale=1.0):
    a = rng.normal(size=(d, d)) * scale
    return a @ a.T + 0.1 * np.eye(d)


# ------------------------------------------------------------------------------------------- FMD

def test_sqrtm_and_trace_match_scipy():
    rng = np.random.default_rng(0)
    for d in (2, 5, 16):
        c1, c2 = _random_spd(rng, d), _random_spd(rng, d, 0.5)
        s = np.asarray(M.sqrtm_psd(jnp.asarray(c1)))
        np.testing.assert_allclose(s, np.real(scipy.linalg.sqrtm(c1)), rtol=2e-4, atol=2e-4)
        ref = np.trace(np.real(scipy.linalg.sqrtm(c1 @ c2)))
        got = float(M.trace_sqrt_product(jnp.asarray(c1), jnp.asarray(c2)))
        assert got == pytest.approx(ref, rel=1e-4)


def test_frechet_distance_matches_scipy_formula():
    rng = np.random.default_rng(1)
    d = 8
    mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
    c1, c2 = _random_spd(rng, d), _random_spd(rng, d, 0.3)
    ref = np.sum((mu1 - mu2) ** 2) + np.trace(c1 + c2 - 2 * np.real(scipy.linalg.sqrtm(c1 @ c2)))
    got = float(M.frechet_distance(*map(jnp.asarray, (mu1, c1, mu2, c2))))
    assert got == pytest.approx(ref, rel=1e-4)


def test_fmd_identical_is_zero_and_shift_is_squared_mean_difference():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(4000, 6)).astype(np.float32)
    assert float(M.fmd(jnp.asarray(x), jnp.asarray(x))) < 1e-3
    shift = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 3.0], np.float32)
    # Same samples shifted: covariances are identical, so FMD = ||shift||^2 exactly (up to float32).
    got = float(M.fmd(jnp.asarray(x + shift), jnp.asarray(x)))
    assert got == pytest.approx(float(shift @ shift), rel=1e-3)
    # Closed form for two Gaussians with isotropic covariances s1^2 I, s2^2 I: D (s1 - s2)^2.
    d = 3
    g = float(M.frechet_distance(jnp.zeros(d), 4.0 * jnp.eye(d), jnp.ones(d), jnp.eye(d)))
    assert g == pytest.approx(d + d * (2.0 - 1.0) ** 2, rel=1e-5)


def test_fmd_mask_excludes_rows_and_shapes_checked():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 3))
    y = np.concatenate([x, 100.0 + rng.normal(size=(50, 3))])
    mask = np.arange(250) < 200
    assert float(M.fmd(jnp.asarray(y), jnp.asarray(x), mask_gen=jnp.asarray(mask))) < 1e-3
    assert float(M.fmd(jnp.asarray(y), jnp.asarray(x))) > 100.0
    with pytest.raises(ShapeError):
        M.fmd(jnp.zeros((10, 3)), jnp.zeros((10, 4)))


# ---------------------------------------------------------------------------------- foot skating

def _sliding_foot(frames=61, fps=30.0, speed=0.6, height=0.0):
    t = np.arange(frames) / fps
    p = np.zeros((frames, 1, 3), np.float32)
    p[:, 0, 0] = speed * t
    p[:, 0, 1] = height
    return jnp.asarray(p)


def test_foot_skating_constant_speed_known_heights():
    fps, speed, big_h = 30.0, 0.6, 0.025
    on_ground = float(M.foot_skating(_sliding_foot(fps=fps, speed=speed), fps, height_threshold=big_h))
    assert on_ground == pytest.approx(speed, rel=1e-4)
    h = 0.01
    mid = float(M.foot_skating(_sliding_foot(fps=fps, speed=speed, height=h), fps, height_threshold=big_h))
    assert mid == pytest.approx(speed * (2 - 2 ** (h / big_h)), rel=1e-4)
    above = float(M.foot_skating(_sliding_foot(fps=fps, speed=speed, height=0.03), fps,
                                 height_threshold=big_h))
    assert above == 0.0
    # Heel threshold 3.3 cm: a foot at 3 cm still skates.
    heel = float(M.foot_skating(_sliding_foot(fps=fps, speed=speed, height=0.03), fps,
                                height_threshold=M.HEEL_HEIGHT_THRESHOLD))
    assert heel == pytest.approx(speed * (2 - 2 ** (0.03 / 0.033)), rel=1e-4)


def test_foot_skating_fps_terrain_offset_and_mask():
    speed = 0.5
    # Same motion sampled at 60 fps gives the same m/s.
    a = float(M.foot_skating(_sliding_foot(fps=60.0, speed=speed), 60.0))
    assert a == pytest.approx(speed, rel=1e-4)
    # Foot 0.3 m up but the terrain is there too: on the surface, full skating.
    p = _sliding_foot(speed=speed, height=0.3)
    terr = jnp.full(p.shape[:2], 0.3)
    assert float(M.foot_skating(p, 30.0, terrain_height=terr)) == pytest.approx(speed, rel=1e-4)
    # Ankle joint 8 cm above its sole: the offset brings it to h = 0.
    p = _sliding_foot(speed=speed, height=0.08)
    assert float(M.foot_skating(p, 30.0)) == 0.0
    assert float(M.foot_skating(p, 30.0, foot_height_offset=0.08)) == pytest.approx(speed, rel=1e-3)
    # A standing foot plus a sliding foot: mean over feet is half the speed.
    both = jnp.concatenate([_sliding_foot(speed=speed), jnp.zeros((61, 1, 3))], axis=1)
    assert float(M.foot_skating(both, 30.0)) == pytest.approx(speed / 2, rel=1e-4)
    # Masked tail with a teleport: excluded.
    p = np.array(_sliding_foot(speed=speed))
    p[50:, 0, 0] += 10.0
    mask = np.arange(61) < 50
    assert float(M.foot_skating(jnp.asarray(p), 30.0, mask=jnp.asarray(mask))) == pytest.approx(speed, rel=1e-4)
    assert float(M.foot_skating(jnp.asarray(p), 30.0)) > 2 * speed


def test_foot_skating_batch_equals_loop():
    rng = np.random.default_rng(4)
    b, f, n = 5, 40, 4
    p = rng.normal(scale=0.02, size=(b, f, n, 3)).cumsum(axis=1).astype(np.float32)
    p[..., 1] = np.abs(p[..., 1])
    mask = np.arange(f)[None, :] < rng.integers(10, f, size=(b, 1))
    fps = np.array([30.0, 60.0, 50.0, 120.0, 24.0], np.float32)
    thr = jnp.array([0.033, 0.025, 0.033, 0.025])
    got = np.asarray(M.foot_skating_batch(jnp.asarray(p), jnp.asarray(fps), mask=jnp.asarray(mask),
                                          height_threshold=thr))
    loop = [float(M.foot_skating(jnp.asarray(p[i]), float(fps[i]), mask=jnp.asarray(mask[i]),
                                 height_threshold=thr)) for i in range(b)]
    np.testing.assert_allclose(got, loop, rtol=1e-5)
    shared = np.asarray(M.foot_skating_batch(jnp.asarray(p), 30.0))
    np.testing.assert_allclose(shared, [float(M.foot_skating(jnp.asarray(q), 30.0)) for q in p], rtol=1e-5)
    jitted = jax.jit(lambda q: M.foot_skating_batch(q, 30.0))(jnp.asarray(p))
    np.testing.assert_allclose(np.asarray(jitted), shared, rtol=1e-5)


def test_pad_clips_then_batch_equals_per_clip():
    rng = np.random.default_rng(7)
    clips = [rng.normal(scale=0.01, size=(n, 2, 3)).cumsum(0).astype(np.float32) for n in (12, 30, 21)]
    padded, mask = M.pad_clips(clips)
    assert padded.shape == (3, 30, 2, 3) and mask.sum(1).tolist() == [12, 30, 21]
    np.testing.assert_array_equal(padded[0, 12:], np.broadcast_to(clips[0][-1], (18, 2, 3)))
    got = np.asarray(M.foot_skating_batch(jnp.asarray(padded), 30.0, mask=jnp.asarray(mask)))
    np.testing.assert_allclose(got, [float(M.foot_skating(jnp.asarray(c), 30.0)) for c in clips], rtol=1e-5)
    with pytest.raises(ShapeError):
        M.pad_clips(clips, length=20)
    with pytest.raises(ShapeError):
        M.pad_clips([np.zeros((3, 2, 3)), np.zeros((3, 1, 3))])


def test_foot_inputs_are_shape_checked():
    with pytest.raises(ShapeError):
        M.foot_skating(jnp.zeros((10, 2)), 30.0)
    with pytest.raises(ShapeError):
        M.penetration(jnp.zeros((10, 2, 3)), terrain_height=jnp.zeros((10, 3)))
    with pytest.raises(ShapeError):
        M.floating(jnp.zeros((10, 2, 3)), jnp.zeros((10, 1), bool))


# ------------------------------------------------------------------------ penetration / floating

def test_penetration_half_frames_at_minus_two_cm():
    f = 40
    p = np.zeros((f, 2, 3), np.float32)
    p[: f // 2, 0, 1] = -0.02
    r = M.penetration(jnp.asarray(p))
    assert float(r.ratio) == pytest.approx(0.5)
    assert float(r.mean_depth) == pytest.approx(0.02, rel=1e-5)
    assert float(r.max_depth) == pytest.approx(0.02, rel=1e-5)
    # Within a 3 cm tolerance it does not count.
    assert float(M.penetration(jnp.asarray(p), tolerance=0.03).ratio) == 0.0
    # 5 mm below the ground stays under the default 1 cm tolerance.
    q = np.zeros((f, 1, 3), np.float32)
    q[:, 0, 1] = -0.005
    assert float(M.penetration(jnp.asarray(q)).ratio) == 0.0
    # Against terrain at 0.5 m: a foot at 0.47 m is 3 cm inside it in every frame.
    q[:, 0, 1] = 0.47
    r = M.penetration(jnp.asarray(q), terrain_height=jnp.full((f, 1), 0.5))
    assert float(r.ratio) == 1.0 and float(r.mean_depth) == pytest.approx(0.03, rel=1e-4)
    # Mask: only the first 10 frames count (all penetrating).
    mask = np.arange(f) < 10
    assert float(M.penetration(jnp.asarray(p), mask=jnp.asarray(mask)).ratio) == 1.0


def test_floating_contact_feet_above_surface():
    f = 20
    p = np.zeros((f, 2, 3), np.float32)
    p[:, 0, 1] = 0.05          # foot 0 hovers 5 cm up the whole clip
    contacts = np.zeros((f, 2), bool)
    contacts[:5, 0] = True      # but is marked in contact for 5 frames
    contacts[:, 1] = True       # foot 1 is on the ground and in contact: fine
    assert float(M.floating(jnp.asarray(p), jnp.asarray(contacts))) == pytest.approx(5 / f)
    assert float(M.floating(jnp.asarray(p), jnp.asarray(contacts), tolerance=0.06)) == 0.0


def test_penetration_and_floating_batch_equal_loop():
    rng = np.random.default_rng(5)
    b, f, n = 4, 30, 2
    p = rng.normal(scale=0.03, size=(b, f, n, 3)).astype(np.float32)
    terr = rng.normal(scale=0.01, size=(b, f, n)).astype(np.float32)
    mask = np.arange(f)[None, :] < rng.integers(5, f, size=(b, 1))
    contacts = rng.random((b, f, n)) < 0.5
    got = M.penetration_batch(jnp.asarray(p), mask=jnp.asarray(mask), terrain_height=jnp.asarray(terr))
    fl = M.floating_batch(jnp.asarray(p), jnp.asarray(contacts), mask=jnp.asarray(mask),
                          terrain_height=jnp.asarray(terr))
    for i in range(b):
        one = M.penetration(jnp.asarray(p[i]), mask=jnp.asarray(mask[i]), terrain_height=jnp.asarray(terr[i]))
        for field in M.Penetration._fields:
            assert float(getattr(got, field)[i]) == pytest.approx(float(getattr(one, field)), abs=1e-7)
        one_fl = M.floating(jnp.asarray(p[i]), jnp.asarray(contacts[i]), mask=jnp.asarray(mask[i]),
                            terrain_height=jnp.asarray(terr[i]))
        assert float(fl[i]) == pytest.approx(float(one_fl))
    assert float(jnp.max(got.ratio)) > 0.0   # the random data does penetrate somewhere


# ---------------------------------------------------------------------------- MPJPE and success

def test_mpjpe_mm_and_success():
    f, j = 10, 3
    ref = np.zeros((f, j, 3), np.float32)
    pred = ref.copy()
    pred[:, 0, 0] = 0.03        # joint 0 off by 3 cm everywhere
    assert float(M.mpjpe(jnp.asarray(pred), jnp.asarray(ref))) == pytest.approx(10.0, rel=1e-4)
    assert float(M.mpjpe(jnp.asarray(pred), jnp.asarray(ref), joint_mask=jnp.array([1, 0, 0]))) == \
        pytest.approx(30.0, rel=1e-4)
    assert bool(M.tracking_success(jnp.asarray(pred), jnp.asarray(ref)))
    pred[7, 2, 1] = 0.6         # one joint, one frame, 0.6 m off: fails ("max")
    assert not bool(M.tracking_success(jnp.asarray(pred), jnp.asarray(ref)))
    # ... but with the per-frame mean (0.6+0.03)/3 = 0.21 m < 0.5 m the PHC "mean" variant passes
    assert bool(M.tracking_success(jnp.asarray(pred), jnp.asarray(ref), reduction="mean"))
    # ... and masking that frame out makes it pass again
    mask = np.arange(f) != 7
    assert bool(M.tracking_success(jnp.asarray(pred), jnp.asarray(ref), mask=jnp.asarray(mask)))
    # exactly at the threshold is not a failure (strictly "over 0.5 m")
    pred[7, 2, 1] = 0.5
    assert bool(M.tracking_success(jnp.asarray(pred), jnp.asarray(ref)))
    with pytest.raises(PompInputError):
        M.tracking_success(jnp.asarray(pred), jnp.asarray(ref), reduction="median")


def test_mpjpe_success_batch_equal_loop_and_summary():
    rng = np.random.default_rng(6)
    b, f, j = 6, 20, 5
    ref = rng.normal(size=(b, f, j, 3)).astype(np.float32)
    pred = ref + rng.normal(scale=0.02, size=ref.shape).astype(np.float32)
    pred[1, 3, 2] += 1.0
    pred[4, -1, 0] += 2.0
    mask = np.ones((b, f), bool)
    mask[4, -1] = False         # clip 4's outlier is on a padded frame
    err = np.asarray(M.mpjpe_batch(jnp.asarray(pred), jnp.asarray(ref), mask=jnp.asarray(mask)))
    ok = np.asarray(M.tracking_success_batch(jnp.asarray(pred), jnp.asarray(ref), mask=jnp.asarray(mask)))
    for i in range(b):
        assert err[i] == pytest.approx(float(M.mpjpe(jnp.asarray(pred[i]), jnp.asarray(ref[i]),
                                                     mask=jnp.asarray(mask[i]))), rel=1e-5)
    assert ok.tolist() == [True, False, True, True, True, True]
    s = M.tracking_summary(jnp.asarray(pred), jnp.asarray(ref), mask=jnp.asarray(mask))
    assert s["success_rate"] == pytest.approx(5 / 6)
    assert s["num_clips"] == 6
    assert s["mpjpe_success_mm"] == pytest.approx(float(np.mean(err[ok])), rel=1e-5)
    assert s["mpjpe_mm"] > s["mpjpe_success_mm"]


# ----------------------------------------------------------------------- runtime, params, report

def test_runtime_per_frame_and_param_count():
    x = jnp.ones((64, 64))
    stats = M.runtime_per_frame(lambda a: a @ a, x, frames_per_call=4, warmup=2, repeats=5)
    assert stats.repeats == 5 and stats.frames_per_call == 4
    assert 0.0 < stats.min_ms <= stats.median_ms <= stats.max_ms
    assert stats.std_ms >= 0.0
    params = {"a": jnp.zeros((3, 4)), "b": [jnp.zeros(5), {"c": jnp.zeros((2, 2, 2))}]}
    assert M.parameter_count(params) == 12 + 5 + 8
    assert M.format_param_count(55_460_000) == "55.46M"
    assert M.format_param_count(950) == "950"
    with pytest.raises(PompInputError):
        M.runtime_per_frame(lambda a: a, x, frames_per_call=0)


# ------------------------------------------------------------------------------------------ jerk

def test_jerk_is_the_third_derivative_at_30_fps_over_valid_frames_and_joints():
    """x = t^3 has jerk 6 m/s^3 whatever the rate; constant velocity 0; a +-1 mm jitter on alternate 60 fps frames
    vanishes at 30 fps (subsampling first, issue 22's measure); masked frames and joints do not count."""
    fps = 60.0
    t = np.arange(120) / fps
    p = np.zeros((3, 120, 2, 3), np.float32)
    p[0, :, :, 0] = (t ** 3)[:, None]
    p[1, :, :, 2] = 1.3 * t[:, None]
    p[2, :, :, 1] = 0.001 * (-1.0) ** np.arange(120)[:, None]
    j = np.asarray(M.jerk_batch(jnp.asarray(p), fps))
    np.testing.assert_allclose(j, [6.0, 0.0, 0.0], rtol=0.02, atol=0.05)
    at60 = np.asarray(M.jerk_batch(jnp.asarray(p), fps, target_fps=60.0))
    assert at60[2] == pytest.approx(8 * 0.001 * 60.0 ** 3, rel=1e-3)          # the jitter seen at 60 fps
    spiked = p.copy()
    spiked[0, 100:, 0, 1] += 0.5                                                # a jump after frame 100
    mask = np.zeros((3, 120), bool)
    mask[:, :96] = True                                                         # frames 96.. (k = 48..) excluded
    np.testing.assert_allclose(np.asarray(M.jerk_batch(jnp.asarray(spiked), fps, mask=jnp.asarray(mask)))[0], 6.0,
                               rtol=0.02)
    assert float(M.jerk_batch(jnp.asarray(spiked), fps)[0]) > 100.0
    only = np.asarray(M.jerk_batch(jnp.asarray(spiked), fps, joint_mask=jnp.asarray([False, True])))[0]
    assert only == pytest.approx(6.0, rel=0.02)                                 # the jumping joint left out
    with pytest.raises(PompInputError, match="multiple"):
        M.jerk_batch(jnp.asarray(p), 50.0)


def test_markdown_table():
    res = {"POMP": {"fmd": 1.0234, "foot_skating": jnp.asarray(0.0612), "penetration": 0.0,
                    "params": "55.46M"},
           "PFNN": {"fmd": 10.25, "penetration": 0.144, "params": None}}
    md = markdown_table(res, headers={"fmd": "FMD ↓"})
    lines = md.strip().split("\n")
    assert lines[0] == "| Model | FMD ↓ | foot_skating | penetration | params |"
    assert lines[1] == "|---|---:|---:|---:|---:|"
    assert lines[2] == "| POMP | 1.02 | 0.061 | 0.0% | 55.46M |"
    assert lines[3] == "| PFNN | 10.25 | — | 14.4% | — |"
    assert format_value(True) == "yes" and format_value(float("nan")) == "—"
    assert format_value("a|b") == "a\\|b"


# ------------------------------------------------------------------------------------ real data

def test_real_mocap_feet_skate_little_and_drifting_feet_skate(data_root):
    """Bandai-Namco standing clips: planted toes barely skate; the same clips dragged sideways at
    0.5 m/s skate at about that speed whenever the toes are near the ground."""
    import tarfile

    from conftest import require
    from pomp_jax.motion.bvh import parse_bvh
    from pomp_jax.motion.skeleton import fk_clip

    archive = require(data_root / "bandai-namco" / "bandai-namco-2.tar.xz")
    toes, fps = [], None
    with tarfile.open(archive, "r:xz") as tar:
        for m in tar:
            if m.name.endswith(".bvh"):
                clip = parse_bvh(tar.extractfile(m).read().decode(), source=m.name, scale=0.01)
                gp = np.asarray(fk_clip(clip))
                idx = [clip.skeleton.index("Toes_L"), clip.skeleton.index("Toes_R")]
                toes.append(gp[:, idx].astype(np.float32))
                fps = clip.fps
                if len(toes) == 3:
                    break
    padded, mask = M.pad_clips(toes)
    # The surface under each toe: its 5th-percentile height over the clip (toe joints sit above the sole).
    rest = np.stack([np.percentile(t[:, :, 1], 5, axis=0) for t in toes])
    terr = jnp.asarray(np.broadcast_to(rest[:, None, :], padded.shape[:3]).astype(np.float32))
    real = np.asarray(M.foot_skating_batch(jnp.asarray(padded), fps, mask=jnp.asarray(mask), terrain_height=terr))
    drift = padded.copy()
    drift[..., 0] += 0.5 * (np.arange(padded.shape[1]) / fps)[None, :, None]
    dragged = np.asarray(M.foot_skating_batch(jnp.asarray(drift), fps, mask=jnp.asarray(mask), terrain_height=terr))
    assert np.all(real < 0.05), real
    assert np.all(dragged > 0.3), dragged
    assert np.all(dragged <= 0.5 + real + 1e-3)


def test_foot_collider_clearance_dresses_poses_in_the_simulated_characters_feet():
    """The collider penetration of ``scoring.evaluate``: the same pose lowered by 3 cm is 3 cm lower; the floor offset
    raises it; penetration counts the frames with a foot collider more than the tolerance below ground."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from sim_helpers import tiny_skeleton

    from pomp_jax.eval.metrics import collider_metrics
    from pomp_jax.sim.clearance import foot_collider_clearance
    from pomp_jax.sim.character import build_character

    sk = tiny_skeleton()
    ch = build_character(sk)
    rest = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (1, sk.num_joints, 1))
    root = np.array([[0.0, 0.95, 0.0], [0.0, 0.92, 0.0], [0.5, 0.95, 2.0]])
    clear = foot_collider_clearance(ch, 0.0, root[None], np.repeat(rest, 3, 0)[None])
    assert clear.shape == (1, 3, sum(1 for n in ch.colliders if "foot" in n or "toe" in n))
    np.testing.assert_allclose(clear[0, 1] - clear[0, 0], -0.03, atol=1e-6)
    np.testing.assert_allclose(clear[0, 2], clear[0, 0], atol=1e-6)          # horizontal moves change nothing
    raised = foot_collider_clearance(ch, 0.05, root[None], np.repeat(rest, 3, 0)[None])
    np.testing.assert_allclose(raised - clear, 0.05, atol=1e-6)
    # rest pose: the lowest foot collider sits near the joints' ground; put it 5 mm under, then 30 mm under
    base = float(clear[0, 0].min())
    two = foot_collider_clearance(ch, -base, np.array([[[0, 0.95 - 0.005, 0], [0, 0.95 - 0.03, 0]]]),
                                  np.repeat(rest, 2, 0)[None])
    m = collider_metrics(two, np.ones((1, 2), bool), tolerance=0.01)
    assert m["collider_penetration"] == pytest.approx(0.5)
    assert m["collider_penetration_mean_depth_m"] == pytest.approx(0.03, abs=1e-5)
    assert collider_metrics(two, np.array([[True, False]]))["collider_penetration"] == 0.0
    # the demo's metrics JSON: per character and mean, beside the foot-joint measure
    from pomp_jax.outputs import add_collider_penetration

    metrics = {"frames": 2, "per_character": [{}, {}], "mean": {}, "definitions": {}}
    roots = np.array([[[0, 0.95 - 0.005, 0], [0, 0.95 - 0.03, 0]], [[0, 0.95 - 0.005, 0], [0, 0.95, 0]]])
    add_collider_penetration(metrics, ch, -base, roots, np.repeat(rest, 2, 0)[None].repeat(2, 0))
    assert [c["collider_penetration_ratio"] for c in metrics["per_character"]] == pytest.approx([0.5, 0.0])
    assert metrics["mean"]["collider_penetration_ratio"] == pytest.approx(0.25)
    assert metrics["per_character"][0]["collider_penetration_mean_depth_m"] == pytest.approx(0.03, abs=1e-5)
    assert metrics["definitions"]["collider_penetration_tolerance_m"] == 0.01


def test_foot_collider_clearance_on_a_step_reads_the_terrain_under_each_corner():
    """A foot box straddling a step's edge is measured at its corners: raised onto the step it clears it; a box
    wholly before the step is measured against the floor, not against the step ahead of its centre."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from sim_helpers import tiny_skeleton

    from pomp_jax.sim.clearance import foot_collider_clearance
    from pomp_jax.sim.character import build_character
    from pomp_jax.sim.terrain import TerrainConfig, make_terrain

    sk = tiny_skeleton()
    ch = build_character(sk)
    rest = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (1, 1, sk.num_joints, 1))
    flat = foot_collider_clearance(ch, 0.0, np.array([[[0.0, 0.95, 0.0]]]), rest)[0, 0]
    stairs = make_terrain(0, TerrainConfig(kind="stairs", stair_start=1.0, stair_height=0.12, stair_depth=2.0))
    # well before the step (feet end ~0.2 m ahead of the root): as on flat ground
    before = foot_collider_clearance(ch, 0.0, np.array([[[0.0, 0.95, 0.3]]]), rest, stairs)[0, 0]
    np.testing.assert_allclose(before, flat, atol=1e-6)
    # root at the edge: the toes reach over it, their front corners stand 12 cm into the step
    edge = foot_collider_clearance(ch, 0.0, np.array([[[0.0, 0.95, 0.95]]]), rest, stairs)[0, 0]
    assert edge.min() < flat.min() - 0.1
    # the whole body lifted onto the step, well past its edge: clear of it as on flat ground
    on = foot_collider_clearance(ch, 0.0, np.array([[[0.0, 1.07, 1.8]]]), rest, stairs)[0, 0]
    np.testing.assert_allclose(on, flat, atol=1e-6)


def test_fall_summary_counts_frames_below_half_the_standing_height():
    h = np.full((3, 10), 0.9)
    h[1, 6:] = 0.3                      # falls at frame 6, stays down
    h[2, 2] = 0.44                      # one frame just below 0.45
    mask = np.ones((3, 10), bool)
    mask[2, :3] = False                 # ... but not counted
    out = M.fall_summary(h, 0.9, mask)
    assert out["clips_fallen"] == 1 and out["first_fall_frame"] == [None, 6, None]
    assert out["fallen_frames"] == [0, 4, 0]
    assert out["fallen_share"] == pytest.approx((4 / 10) / 3)
    with pytest.raises(PompInputError, match="standing_height"):
        M.fall_summary(h, 0.0)
    with pytest.raises(ShapeError):
        M.fall_summary(h[0], 0.9)

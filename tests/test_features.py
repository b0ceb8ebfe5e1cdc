"""Motion variables on procedural clips with known ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from pomp_jax.motion import rotations as R
from pomp_jax.motion.features import (FeatureConfig, across_pairs, foot_joints, motion_features, root_frame_to_world,
                                      rotate_y)
from pomp_jax.motion.skeleton import fk_clip_full
from pomp_jax.motion.synthetic import synthetic_walk


def _features(clip, cfg=FeatureConfig(), ground=None):
    clip = clip.replace(translations=clip.translations * 0.01)      # cm -> m
    gr, gp = fk_clip_full(clip)
    n = clip.skeleton.names
    pairs = [(n.index("LeftUpperLeg"), n.index("RightUpperLeg")), (n.index("LeftUpperArm"), n.index("RightUpperArm"))]
    return motion_features(clip, gr, gp, root=0, pairs=pairs, feet=foot_joints(clip.skeleton), cfg=cfg,
                           ground=ground), gp


def test_velocities_are_finite_differences_in_the_root_frame():
    feats, gp = _features(synthetic_walk(fps=60, turn_rate=0.4))
    yaw = feats["root_yaw"].astype(np.float64)
    world_v = (gp[1:] - gp[:-1]) * 60.0
    expected = rotate_y(world_v, -yaw[1:, None])
    np.testing.assert_allclose(feats["velocities"][1:], expected, atol=2e-4)
    # positions are in the root frame: the root joint sits above the origin at hip height
    np.testing.assert_allclose(feats["positions"][:, 0, [0, 2]], 0.0, atol=1e-5)


def test_straight_walk_root_velocity_and_trajectory():
    feats, _ = _features(synthetic_walk(fps=60, speed_mps=1.5, seconds=6))
    mid = slice(120, 240)
    np.testing.assert_allclose(feats["root_velocity"][mid, 1], 1.5, atol=0.02)   # forward (z) speed
    np.testing.assert_allclose(feats["root_velocity"][mid, 0], 0.0, atol=0.05)
    np.testing.assert_allclose(feats["root_velocity"][mid, 2], 0.0, atol=0.1)
    # trajectory samples every 1/6 s: the +6 sample is 1 s ahead at 1.5 m/s
    np.testing.assert_allclose(feats["traj_positions"][180, 12], [0.0, 1.5], atol=0.05)
    np.testing.assert_allclose(feats["traj_positions"][180, 0], [0.0, -1.5], atol=0.05)
    np.testing.assert_allclose(feats["traj_positions"][180, 6], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(feats["traj_directions"][180, :, 1], 1.0, atol=0.01)


def test_trajectory_window_clamps_at_clip_edges():
    feats, _ = _features(synthetic_walk(fps=60, seconds=3))
    f = feats["positions"].shape[0]
    valid = feats["window_valid"]
    assert not valid[:60].any() and not valid[-60:].any() and valid[60:f - 60].all()
    # frame 0: every past sample is clamped to frame 0 itself
    np.testing.assert_allclose(feats["traj_positions"][0, :7], 0.0, atol=1e-6)
    # last frame: every future sample equals the last frame
    np.testing.assert_allclose(feats["traj_positions"][-1, 6:], 0.0, atol=1e-6)


def test_sample_offsets_follow_the_frame_rate():
    cfg = FeatureConfig()
    assert cfg.sample_offsets(60).tolist() == list(range(-60, 61, 10))
    assert cfg.sample_offsets(30).tolist() == list(range(-30, 31, 5))
    with pytest.raises(ValueError):
        FeatureConfig(trajectory_samples=12)


def test_features_are_invariant_to_a_global_heading_change():
    a, _ = _features(synthetic_walk(fps=60, turn_rate=0.2, start_yaw=0.0))
    b, _ = _features(synthetic_walk(fps=60, turn_rate=0.2, start_yaw=1.3))
    for k in ("positions", "velocities", "root_velocity", "traj_positions", "traj_directions", "rot6d"):
        np.testing.assert_allclose(a[k], b[k], atol=2e-4, err_msg=k)
    np.testing.assert_allclose(np.angle(np.exp(1j * (b["root_yaw"] - a["root_yaw"]))), 1.3, atol=1e-4)


def test_across_pairs_skip_coincident_and_descendant_joints():
    clip = synthetic_walk(fps=30).replace()
    clip = clip.replace(translations=clip.translations * 0.01)
    _, gp = fk_clip_full(clip)
    n = clip.skeleton.names
    pairs = [(n.index(f"Left{p}"), n.index(f"Right{p}")) for p in ("UpperLeg", "LowerLeg", "UpperArm", "Hand")]
    chosen = across_pairs(clip.skeleton, gp, pairs)
    assert chosen == [(n.index("LeftUpperLeg"), n.index("RightUpperLeg")),
                      (n.index("LeftUpperArm"), n.index("RightUpperArm"))]


def test_root_frame_stands_on_the_ground_under_the_root():
    """With a terrain (``ground``), the root frame's origin is the terrain height under the root: the
    positions are the flat ones lowered by it, the root path and velocities are unchanged, and
    ``root_frame_to_world`` inverts them."""
    clip = synthetic_walk(seconds=2.0, fps=30.0, speed_mps=1.2)
    flat, gp = _features(clip)

    def slope(xz):
        return 0.1 * np.asarray(xz)[..., 1] + 0.05

    on, _ = _features(clip, ground=slope)
    g = slope(flat["root_position"][:, [0, 2]])
    np.testing.assert_allclose(on["ground_height"], g, atol=1e-6)
    np.testing.assert_allclose(on["positions"][..., 1], flat["positions"][..., 1] - g[:, None], atol=1e-5)
    for k in ("velocities", "root_velocity", "traj_positions", "rot6d"):
        np.testing.assert_allclose(on[k], flat[k], atol=1e-5, err_msg=k)
    assert "ground_height" not in flat
    back = root_frame_to_world(on["positions"], on["root_position"], on["root_yaw"], on["ground_height"])
    np.testing.assert_allclose(back, gp, atol=1e-5)
    np.testing.assert_allclose(root_frame_to_world(flat["positions"], flat["root_position"], flat["root_yaw"]), gp,
                               atol=1e-5)

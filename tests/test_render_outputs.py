"""Rollout outputs without a simulator: BVH of simulated poses (FK of the file read back = the loop's joint
positions), the metrics JSON on constructed motions, videos from both renderers (MuJoCo in a subprocess
with MUJOCO_GL=egl, skipped where no GL context can be made)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pomp_jax.errors import PompInputError
from pomp_jax.motion.bvh import read_bvh
from pomp_jax.motion.skeleton import fk_clip
from pomp_jax.motion.synthetic import synthetic_skeleton
from pomp_jax.outputs import foot_joints, rollout_metrics, write_metrics_json, write_motion_bvh
from pomp_jax.render import RenderScene, VideoConfig, mp4_available, render_frames, write_video
from pomp_jax.sim.terrain import TerrainConfig, make_terrain
from pomp_jax.sim.wrench import Wrench

FPS = 30.0


def skeleton_m(above_root: bool = False):
    sk = synthetic_skeleton()
    sk = sk.replace(offsets=np.asarray(sk.offsets) * 0.01,
                    end_sites=tuple((p, tuple(v * 0.01 for v in o)) for p, o in sk.end_sites))
    if not above_root:
        return sk
    # a joint above the simulated root (like Bandai's joint_Root), with a non-zero offset
    offs = np.concatenate([[[0.1, 0.0, -0.2]], np.asarray(sk.offsets)])
    return sk.replace(names=("joint_Root",) + tuple(sk.names), parents=(-1,) + tuple(p + 1 for p in sk.parents),
                      offsets=offs, end_sites=tuple((p + 1, o) for p, o in sk.end_sites))


def fake_poses(sk, root: int, frames: int, seed: int = 0):
    """Random local rotations (identity above the root), a wandering root position; world joints by the
    loop's own FK (what the loop reports as sim_positions)."""
    rng = np.random.default_rng(seed)
    j = sk.num_joints
    axis = rng.normal(size=(frames, j, 3))
    angle = rng.uniform(0, 1.2, (frames, j, 1))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    rot = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], -1)
    rot[:, :root] = [1.0, 0, 0, 0]
    root_pos = np.stack([np.linspace(0, 2, frames), 0.9 + 0.05 * np.sin(np.arange(frames)),
                         np.linspace(0, -1, frames)], -1)
    return root_pos, rot, world_positions(sk, root_pos, rot, root)


def world_positions(sk, root_pos, rot, root):
    """What the loop's ``_world_positions`` computes (FK with the skeleton's offsets, then the root joint
    moved to root_pos), written independently with scipy rotations: (F, J, 3)."""
    from scipy.spatial.transform import Rotation

    rot = np.asarray(rot, np.float64)
    f, j = rot.shape[:2]
    offs = np.asarray(sk.offsets, np.float64)
    glob, pos = [None] * j, np.zeros((f, j, 3))
    for k in range(j):
        local = Rotation.from_quat(rot[:, k][:, [1, 2, 3, 0]])
        p = sk.parents[k]
        if p < 0:
            glob[k], pos[:, k] = local, offs[k]
        else:
            glob[k], pos[:, k] = glob[p] * local, pos[:, p] + glob[p].apply(offs[k])
    return pos - pos[:, root:root + 1] + np.asarray(root_pos, np.float64).reshape(-1, 1, 3)


@pytest.mark.parametrize("above_root", [False, True])
def test_bvh_round_trip_matches_simulated_joints(tmp_path, above_root):
    sk = skeleton_m(above_root)
    root = 1 if above_root else 0
    root_pos, rot, gp = fake_poses(sk, root, 12)
    path = write_motion_bvh(tmp_path / "sim.bvh", sk, root, root_pos, rot, FPS)
    clip = read_bvh(path)
    assert clip.skeleton.names == sk.names and clip.num_frames == 12 and abs(clip.fps - FPS) < 1e-9
    # every leaf got an End Site (Blender gives leaf bones a length from it)
    leaves = set(range(sk.num_joints)) - set(sk.parents)
    assert leaves <= {p for p, _ in clip.skeleton.end_sites}
    np.testing.assert_allclose(fk_clip(clip), gp, atol=1e-4)
    # the local rotations survive the Euler round trip (up to sign)
    d = np.abs(np.sum(np.asarray(clip.rotations) * rot, -1))
    np.testing.assert_allclose(d, 1.0, atol=1e-6)


def test_bvh_rejects_nan(tmp_path):
    sk = skeleton_m()
    root_pos, rot, _ = fake_poses(sk, 0, 3)
    rot[1, 2] = np.nan
    with pytest.raises(PompInputError, match="NaN"):
        write_motion_bvh(tmp_path / "bad.bvh", sk, 0, root_pos, rot, FPS)


def _standing(sk):
    """The skeleton's rest pose (identity rotations) standing on y = 0, as ``loop.rest_pose`` places it."""
    gp = world_positions(sk, np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, sk.num_joints, 1)), 0)[0]
    return gp - np.array([0.0, gp[:, 1].min(), 0.0])


def test_metrics_on_constructed_motions(tmp_path):
    sk = skeleton_m()
    stand = _standing(sk)
    f = 10
    still = np.broadcast_to(stand, (f,) + stand.shape)
    slide = still + np.arange(f)[:, None, None] / FPS * np.array([1.0, 0.0, 0.0])     # 1 m/s, feet down
    sunk = still - np.array([0.0, 0.05, 0.0])                                          # 5 cm below ground
    fall = still.copy()
    fall[5:] = fall[5:] * np.array([1.0, 0.0, 1.0]) + np.array([0.0, 0.1, 0.0])        # collapsed
    pos = np.stack([still, slide, sunk, fall]).astype(np.float32)
    failed = np.zeros((4, f), bool)
    failed[3, 6] = True
    m = rollout_metrics(pos, failed, sk, 0, FPS, standing=stand, seconds=0.5, compile_seconds=2.0)
    c = m["per_character"]
    assert c[0]["foot_skating_mps"] < 1e-3 and c[0]["penetration_ratio"] == 0.0 and not c[0]["fell"]
    assert abs(c[1]["foot_skating_mps"] - 1.0) < 1e-3 and c[1]["penetration_ratio"] == 0.0
    assert c[2]["penetration_ratio"] == 1.0 and abs(c[2]["penetration_mean_depth_m"] - 0.05) < 1e-4
    assert c[3]["fell"] and c[3]["first_fall_frame"] == 5 and c[3]["fallen_frames"] == 5 and c[3]["failed_frames"] == 1
    assert m["falls"] == 1 and m["characters"] == 4 and m["frames"] == f
    assert abs(m["frames_per_second"] - 4 * f / 0.5) < 1e-9 and abs(m["realtime_factor"] - f / 0.5 / FPS) < 1e-9
    toes, ankles = foot_joints(sk)
    assert m["definitions"]["feet"] == [sk.names[j] for j in toes + ankles]
    back = json.loads(write_metrics_json(tmp_path / "m.json", m).read_text())
    assert back["per_character"][3]["first_fall_frame"] == 5
    # on a slope, standing on the surface is no penetration; the same pose at y = 0 is, uphill
    ter = make_terrain(0, TerrainConfig(kind="slope", slope=0.2, half_extent=4.0))
    on = still + np.array([0.0, 0.0, 2.0])
    on = on + np.array([0.0, 1.0, 0.0]) * (0.2 * on[..., 2:3])
    m2 = rollout_metrics(np.stack([on, still + np.array([0.0, 0.0, 2.0])]).astype(np.float32), failed[:2], sk, 0,
                         FPS, standing=stand, terrain=ter)
    assert m2["per_character"][0]["penetration_ratio"] == 0.0 and m2["per_character"][1]["penetration_ratio"] == 1.0
    assert "frames_per_second" not in m2
    assert m["external_wrench"] is None                   # no wrench given: no simulator
    # the external wrench: pooled over characters and per character; character 1 pushed on frames 2-3
    k = 4
    force = np.zeros((4, f, k))
    force[0] = 0.1
    pushed = np.zeros((4, f, k), bool)
    pushed[1, 2:4] = True
    force[1, 2:4] = 0.5
    m3 = rollout_metrics(pos, failed, sk, 0, FPS, standing=stand, wrench=Wrench(force, np.zeros_like(force), pushed))
    ew = m3["external_wrench"]
    assert ew["steps"] == 4 * f * k and ew["push"]["steps"] == 2 * k and ew["push"]["force_mean"] == 0.5
    assert ew["outside_push"]["share_above"] == f * k / (4 * f * k - 2 * k)       # character 0's steps
    assert m3["per_character"][0]["external_wrench"]["outside_push"]["share_above"] == 1.0
    assert m3["per_character"][1]["external_wrench"]["outside_push"]["force_mean"] == 0.0


def test_matplotlib_video_gif_and_mp4(tmp_path):
    sk = skeleton_m()
    stand = _standing(sk)
    f = 6
    walk = np.stack([stand + np.array([0.0, 0.0, 0.1 * t]) for t in range(f)])
    pos = np.stack([walk, walk + np.array([1.0, 0.0, 0.0])])
    ter = make_terrain(1, TerrainConfig(kind="bumps", half_extent=3.0))
    scene = RenderScene(pos, tuple(sk.parents), FPS, terrain=ter)
    frames, backend = render_frames(scene, VideoConfig(width=96, height=64, fps=15.0, backend="auto"))
    assert backend == "matplotlib"                          # no qpos / MuJoCo model given
    assert frames.shape == (3, 64, 96, 3) and frames.dtype == np.uint8     # 30 fps shown at 15: every 2nd
    assert frames.std() > 5 and np.abs(frames[0].astype(int) - frames[-1]).max() > 0
    from PIL import Image

    gif = write_video(tmp_path / "v.gif", frames, 15.0)
    with Image.open(gif) as im:
        assert im.n_frames == 3 and im.size == (96, 64)
    if mp4_available():
        mp4 = write_video(tmp_path / "v.mp4", frames, 15.0)
        assert mp4.stat().st_size > 100
    with pytest.raises(PompInputError, match="expected .gif or .mp4"):
        write_video(tmp_path / "v.avi", frames, 15.0)
    with pytest.raises(PompInputError, match="needs simulated qpos"):
        render_frames(scene, VideoConfig(backend="mujoco"))


MUJOCO_SCRIPT = r"""
import numpy as np
from pomp_jax.errors import PompInputError
from pomp_jax.motion.synthetic import synthetic_skeleton
from pomp_jax.render import RenderScene, VideoConfig, render_frames
from pomp_jax.sim.character import build_character
from pomp_jax.sim.pose import make_pose_map, poses_to_qpos_np
from pomp_jax.sim.scene import build_model
from pomp_jax.sim.terrain import TerrainConfig, make_terrain
sk = synthetic_skeleton()
sk = sk.replace(offsets=np.asarray(sk.offsets) * 0.01, end_sites=())
ch = build_character(sk)
ter = make_terrain(0, TerrainConfig(kind="bumps", half_extent=3.0))
m = build_model(ch, ter)
pm = make_pose_map(ch, m)
f = 4
root = np.asarray(ch.ref_root_pos)[None] + np.arange(f)[:, None] * np.array([0.0, 0.0, 0.2])
rot = np.broadcast_to(ch.ref_rotations, (f,) + ch.ref_rotations.shape)
q = np.stack([poses_to_qpos_np(pm, root, rot), poses_to_qpos_np(pm, root + [1.0, 0, 0], rot)])
pos = np.zeros((2, f, sk.num_joints, 3)); pos[..., :] = root[None, :, None]
try:
    fr, be = render_frames(RenderScene(pos, tuple(sk.parents), 30.0, qpos=q, mj_model=m, terrain=ter),
                           VideoConfig(width=64, height=48, fps=30.0, backend="mujoco"))
except PompInputError as e:
    print("NOGL", e)
else:
    assert fr.shape == (4, 48, 64, 3) and be == "mujoco", (fr.shape, be)
    # two characters tinted differently: both tints appear
    px = fr.reshape(-1, 3).astype(int)
    red = ((px[:, 0] > px[:, 2] + 40)).sum(); blue = ((px[:, 2] > px[:, 0] + 40)).sum()
    assert red > 10 and blue > 10, (red, blue)
    print("OK", fr.std())
"""


def test_mujoco_renderer_subprocess():
    env = dict(os.environ, MUJOCO_GL="egl", JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", MUJOCO_SCRIPT], capture_output=True, text=True, env=env,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    if "NOGL" in res.stdout:
        pytest.skip(f"no OpenGL context with MUJOCO_GL=egl on this machine: {res.stdout.strip()}")
    assert "OK" in res.stdout


def test_path_following_on_constructed_tracks():
    from pomp_jax.errors import PompInputError
    from pomp_jax.outputs import path_following

    path = np.array([[0.0, 0.0], [0.0, 4.0], [3.0, 4.0]])                 # 4 m up, then 3 m right
    t = np.linspace(0.0, 1.0, 50)
    on = np.stack([np.zeros(50), 4.0 * t], -1)                            # walks the first leg exactly
    r = path_following(on, path, desired_xz=on)
    assert r["path_length_m"] == pytest.approx(7.0)
    assert r["progress_m"] == pytest.approx(4.0, abs=1e-9)
    assert r["cross_track_max_m"] < 1e-9 and r["lag_mean_m"] < 1e-9
    beside = on + np.array([0.5, 0.0])                                     # 0.5 m to the side of the first leg
    r = path_following(beside[:-15], path, desired_xz=on[:-15] + np.array([0.0, 1.0]))   # clear of the corner
    assert r["cross_track_mean_m"] == pytest.approx(0.5, abs=1e-6)
    assert r["lag_mean_m"] == pytest.approx(np.hypot(0.5, 1.0), abs=1e-6)
    r = path_following(np.array([[0.2, 0.0], [2.0, 4.3]]), path)           # ends near the second leg
    assert r["progress_m"] == pytest.approx(6.0, abs=1e-9)
    assert r["cross_track_max_m"] == pytest.approx(0.3, abs=1e-9)
    with pytest.raises(PompInputError, match="2 waypoints"):
        path_following(on, path[:1])


def test_skeleton_view_draws_no_bone_to_a_static_parent_above_the_root():
    """Bandai's joint_Root sits above the simulated root where the capture put it (e.g. the origin): the stick
    figure must not draw a bone from the body to it. Moving that joint anywhere must not change a pixel."""
    sk = skeleton_m(above_root=True)
    root = 1
    _, _, world = fake_poses(sk, root, 4)
    far = world.copy()
    far[:, 0] = [0.0, 0.0, 0.0]                     # static parent left at the origin
    near = world.copy()
    near[:, 0] = world[:, root]                     # ... or on the root joint itself
    cfg = VideoConfig(width=96, height=64, fps=30.0, backend="matplotlib")
    a, _ = render_frames(RenderScene(far[None], tuple(sk.parents), FPS, root=root), cfg)
    b, _ = render_frames(RenderScene(near[None], tuple(sk.parents), FPS, root=root), cfg)
    assert a.std() > 5                              # something was drawn
    np.testing.assert_array_equal(a, b)

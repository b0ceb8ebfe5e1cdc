"""Character builder: colliders from the JSON maps, masses, joints, pose <-> qpos (C MuJoCo only, no MJX)."""

from __future__ import annotations

import sys
import tarfile
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from sim_helpers import parse_bvh_text, tiny_skeleton  # noqa: E402

from pomp_jax.sim.character import CharacterConfig, build_character, fk, rom_from_rotations  # noqa: E402
from pomp_jax.sim.colliders import detect_family  # noqa: E402
from pomp_jax.sim.pose import Pose, make_pose_map, pose_to_qpos, qpos_to_pose  # noqa: E402
from pomp_jax.sim.scene import build_model  # noqa: E402


@pytest.fixture(scope="module")
def bandai(data_root):
    with tarfile.open(data_root / "bandai-namco" / "bandai-namco-1.tar.xz") as t:
        for m in t:
            if m.name.endswith(".bvh"):
                return parse_bvh_text(t.extractfile(m).read().decode(), scale=0.01)


def _mass(model):
    return float(model.body_subtreemass[1])


def test_bandai_character(bandai):
    skel, R, P = bandai
    assert detect_family(skel) == "bandai22"
    rom = rom_from_rotations(skel, R, ref_rotations=R[0])
    ch = build_character(skel, rom=rom, ref_rotations=R[0])
    model = build_model(ch)
    assert 14 <= len(ch.colliders) <= 18
    assert 55.0 <= _mass(model) <= 90.0, _mass(model)
    assert 1.4 < ch.height < 2.0
    assert ch.kinds[0] == "above" and ch.kinds[skel.index("Hips")] == "root"
    # feet: a rear box (heel .. toe joint) on the foot and a front box on the toes, which bend (ball joint)
    assert ch.kinds[skel.index("Toes_L")] == "ball"
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_toes_l")
    assert model.body(model.geom_bodyid[gid]).name == "Toes_L"
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_foot_l")
    # both boxes share one sole plane (the ground of the foot's stance) and meet near the toe joint
    up = {g: d.geom_xmat[g].reshape(3, 3)[:, 1] for g in (foot, gid)}
    sole = {g: d.geom_xpos[g] - up[g] * model.geom_size[g, 1] for g in (foot, gid)}
    assert abs((sole[gid] - sole[foot]) @ up[foot]) < 0.01 and up[foot] @ up[gid] > 0.99
    toe = d.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "Toes_L")]
    front_of_foot = d.geom_xpos[foot] + d.geom_xmat[foot].reshape(3, 3)[:, 2] * model.geom_size[foot, 2]
    assert np.linalg.norm((front_of_foot - toe)[:2]) < 0.02
    # limits come from the data plus the margin, and the data never exceeds them
    assert all(ch.limits[n] >= rom[n] for n in ch.limits)
    assert model.jnt_limited[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "j_Spine")]
    # only character-terrain collisions: no geom pair among character geoms collides
    g = np.arange(1, model.ngeom)
    assert np.all((model.geom_contype[g][:, None] & model.geom_conaffinity[g][None, :]) == 0)
    # standing reference pose touches the ground but does not sink
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lowest = min(data.geom_xpos[i, 2] - (model.geom_size[i, 1] if model.geom_type[i] == 6 else 0)
                 for i in range(1, model.ngeom))
    assert -0.05 < lowest < 0.1


def test_pose_qpos_roundtrip_matches_fk(bandai):
    skel, R, P = bandai
    ch = build_character(skel, ref_rotations=R[0])
    model = build_model(ch)
    pm = make_pose_map(ch, model)
    f = 40
    fixed = [j for j, k in enumerate(ch.kinds) if k == "fixed"]
    rot = R[f].copy()
    rot[fixed] = ch.ref_rotations[fixed]          # welded joints are held at the reference
    pos_w, _ = fk(skel, rot, root_pos=P[f, 0])
    hips = skel.index("Hips")
    pose = Pose(jnp.asarray(pos_w[hips], jnp.float32), jnp.asarray(rot, jnp.float32))
    qpos = np.asarray(pose_to_qpos(pm, pose), np.float64)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    for j in range(hips, skel.num_joints):      # every simulated body sits where FK puts its joint
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, skel.names[j])
        canon = data.xpos[bid] @ np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]])
        np.testing.assert_allclose(canon, pos_w[j], atol=2e-4)
    back = qpos_to_pose(pm, jnp.asarray(qpos, jnp.float32))
    np.testing.assert_allclose(np.asarray(back.root_pos), pos_w[hips], atol=1e-5)
    dots = np.abs(np.sum(np.asarray(back.rotations[hips:]) * rot[hips:], -1))
    assert dots.min() > 1 - 1e-5


def test_height_offset_puts_the_simulator_floor_below_the_dataset_ground(bandai):
    """PoseMap.height_offset: qpos root height = pose root y + offset and back, in the JAX and numpy twins
    (the closed loop's version of the per-clip shift ``pomp simulate`` applies)."""
    from dataclasses import replace

    from pomp_jax.sim.pose import poses_to_qpos_np, qpos_to_poses_np
    from pomp_jax.sim.dataset_sim import stage_ground_offset

    skel, R, P = bandai
    ch = build_character(skel, ref_rotations=R[0])
    pm0 = make_pose_map(ch, build_model(ch))
    pm = replace(pm0, height_offset=0.051)
    hips = skel.index("Hips")
    pose = Pose(jnp.asarray(P[40, hips], jnp.float32), jnp.asarray(R[40], jnp.float32))
    q0, q = np.asarray(pose_to_qpos(pm0, pose)), np.asarray(pose_to_qpos(pm, pose))
    np.testing.assert_allclose(q[2] - q0[2], 0.051, atol=1e-6)
    np.testing.assert_allclose(np.delete(q, 2), np.delete(q0, 2), atol=1e-7)
    np.testing.assert_allclose(np.asarray(qpos_to_pose(pm, jnp.asarray(q)).root_pos), P[40, hips], atol=1e-5)
    qn = poses_to_qpos_np(pm, P[40:41, hips], R[40:41])
    np.testing.assert_allclose(qn[0], q, atol=1e-5)
    root, _ = qpos_to_poses_np(pm, qn)
    np.testing.assert_allclose(root[0], P[40, hips], atol=1e-9)
    # the offset a simulate stage replayed with: median of -ground_m over its flat-ground clips
    stage = {"clips": {"a": {"ground_m": -0.05, "terrain": "flat"}, "b": {"ground_m": -0.052},
                       "c": {"ground_m": -0.06, "terrain": "flat"}, "d": {"ground_m": 0.3, "terrain": "stairs:2"}}}
    assert stage_ground_offset(stage) == pytest.approx(0.052)
    assert stage_ground_offset({}) == 0.0 and stage_ground_offset(None) == 0.0


def test_cmu31_character(data_root):
    text = (data_root / "cmu" / "cmu31-120fps" / "131_01.bvh").read_text()
    skel, R, _ = parse_bvh_text(text, scale=0.056444)   # CMU units -> metres (PFNN's factor)
    assert detect_family(skel) == "cmu31"
    ch = build_character(skel)                          # rest pose is standing for CMU
    model = build_model(ch)
    assert len(ch.colliders) == 18
    assert 1.5 < ch.height < 1.9, ch.height
    assert 50.0 <= _mass(model) <= 90.0, _mass(model)


def test_fallback_character_for_unknown_names():
    ch = build_character(tiny_skeleton())
    assert ch.spec.family == "fallback"
    model = build_model(ch)
    kinds = dict(zip(ch.skeleton.names, ch.kinds))
    assert kinds["LeftToe"] == "fixed" and kinds["LeftLeg"] == "ball"
    assert {"head", "leftfoot", "leftupleg"} <= set(ch.colliders)
    assert 30.0 < _mass(model) < 90.0
    heavier = build_model(build_character(tiny_skeleton(), config=CharacterConfig(density=2100.0)))
    assert abs(_mass(heavier) / _mass(model) - 2.0) < 0.01


def test_feet_boxes_do_not_depend_on_the_reference_pose_of_each_foot():
    """The shipped model's reference pose (frame 0 of a Bandai walk) has the left foot 13 cm up and pitched
    toe-down; its boxes must still match the planted right foot's (same size, same placement on the bone),
    not reach down to the ground of that pose (they came out 23 cm tall before)."""
    from pomp_jax.bundle import load_bundle
    from pomp_jax.demo import DEFAULT_MODEL

    b = load_bundle(DEFAULT_MODEL)
    sk = b.skeleton
    pos, _ = fk(sk, b.ref_rotations)
    assert pos[sk.index("Foot_L"), 1] - pos[sk.index("Foot_R"), 1] > 0.1          # the premise: left foot lifted
    model = build_model(build_character(sk, ref_rotations=b.ref_rotations))
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    gid = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("c_foot_l", "c_foot_r",
                                                                               "c_toes_l", "c_toes_r")}
    for a, c in (("c_foot_l", "c_foot_r"), ("c_toes_l", "c_toes_r")):
        np.testing.assert_allclose(model.geom_size[gid[a]], model.geom_size[gid[c]], atol=1e-3)

    def bone_angle(geom, ankle, toe):      # angle between the box's up axis and the ankle -> toe joint line
        bid = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in (ankle, toe)}
        line = d.xpos[bid[toe]] - d.xpos[bid[ankle]]
        up = d.geom_xmat[gid[geom]].reshape(3, 3)[:, 1]
        return np.degrees(np.arccos(line @ up / np.linalg.norm(line)))

    assert abs(bone_angle("c_foot_l", "Foot_L", "Toes_L") - bone_angle("c_foot_r", "Foot_R", "Toes_R")) < 1.0
    # the lifted foot's box is off the ground in the reference pose; the planted one's is on it
    bottom = {n: d.geom_xpos[g, 2] - np.abs(d.geom_xmat[g].reshape(3, 3)[2]) @ model.geom_size[g] for n, g in gid.items()}
    assert bottom["c_foot_l"] - bottom["c_foot_r"] > 0.05

"""Retargeting clips onto one training skeleton (motion/onto.py): maps, the IK's FK, and DeepMimic on Bandai."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from pomp_jax.errors import PompInputError
from pomp_jax.motion import onto
from pomp_jax.motion.skeleton import fk_clip_full, fk_positions_scan, forward_kinematics
from pomp_jax.motion.types import Skeleton

from conftest import first_tar_members

#: bound on the per-frame RMS distance (over the 19 mapped joints) between the Bandai joints and the scaled
#: DeepMimic points. Most of it is the difference in proportions: DeepMimic's shoulders are 7 cm wider and
#: higher than Bandai's after scaling, which no pose can remove (docs/data.md measures every clip).
RESIDUAL_MEAN_MM = 40.0
RESIDUAL_MAX_MM = 60.0


def test_shipped_maps_parse_and_name_real_joints():
    maps = {m.name: m for m in onto.shipped_maps()}
    assert {"humanoid3d->bandai22", "cmu31->bandai22"} <= set(maps)
    dm = maps["humanoid3d->bandai22"]
    assert len(dm.targets) == 19 and "Shoulder_L" not in dm.targets and "joint_Root" not in dm.targets
    assert dm.source_names() <= {"root", "chest", "neck", "left_hip", "left_knee", "left_ankle", "right_hip",
                                 "right_knee", "right_ankle", "left_shoulder", "left_elbow", "left_wrist",
                                 "right_shoulder", "right_elbow", "right_wrist"}
    i = dm.targets.index("Spine")
    assert (dm.joint_a[i], dm.joint_b[i]) == ("root", "chest") and 0 < dm.t[i] < 1


def test_map_errors_name_file_and_key(tmp_path):
    def write(obj):
        p = tmp_path / "m.json"
        p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
        return p

    with pytest.raises(PompInputError, match=r"m\.json:1: not valid JSON"):
        onto.read_skeleton_map(write("{"))
    with pytest.raises(PompInputError, match=r"m\.json \[targets\]"):
        onto.read_skeleton_map(write({"name": "x"}))
    with pytest.raises(PompInputError, match=r"m\.json \[targets\.Hips\.offset\]"):
        onto.read_skeleton_map(write({"targets": {"Hips": {"joint": "root", "offset": [0, 1]}}}))
    with pytest.raises(PompInputError, match=r"m\.json \[targets\.Hips\]: unknown keys \['jiont'\]"):
        onto.read_skeleton_map(write({"targets": {"Hips": {"jiont": "root"}}}))
    with pytest.raises(PompInputError, match=r"m\.json \[targets\.Spine\.between\]"):
        onto.read_skeleton_map(write({"targets": {"Spine": {"between": ["root"]}}}))
    with pytest.raises(PompInputError, match=r"m\.json \[targets\.Spine\.weight\]"):
        onto.read_skeleton_map(write({"targets": {"Spine": {"joint": "a", "weight": 0}}}))
    with pytest.raises(PompInputError, match=r"m\.json: skeleton map not found"):
        onto.read_skeleton_map(tmp_path / "nope" / "m.json")
    a = Skeleton(("a", "b"), (-1, 0), np.zeros((2, 3)))
    with pytest.raises(PompInputError, match="no skeleton map fits.*--onto-map"):
        onto.find_map(a, a)


def test_ik_fk_equals_the_project_fk():
    """The IK's scan FK (rotation matrices) == the level-wise FK, NumPy and jitted JAX, to 1e-5."""
    rng = np.random.default_rng(0)
    parents = (-1, 0, 1, 2, 1, 4, 0, 6, 7)
    q = rng.normal(size=(9, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(9, 3))
    sk = Skeleton(tuple(f"j{i}" for i in range(9)), parents, t)
    want_r, want = (np.asarray(a) for a in jax.jit(lambda q, t: forward_kinematics(sk, q, t))(q, t))
    got_r, got = forward_kinematics(sk, q, t)
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(got_r * want_r, -1)), 1.0, atol=1e-5)
    from pomp_jax.motion.rotations import axis_angle_to_quat, quat_to_matrix

    np.testing.assert_allclose(np.asarray(fk_positions_scan(parents, quat_to_matrix(q), t)), want, atol=1e-5)
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(np.asarray(onto._rodrigues(v)), quat_to_matrix(axis_angle_to_quat(v)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(onto._rodrigues(np.zeros((1, 3)))), np.eye(3)[None], atol=1e-7)


def test_deepmimic_onto_bandai_through_prepare(data_root, tmp_path):
    """One mixed dataset: a Bandai clip and two real DeepMimic clips given as two sources, ``onto`` the Bandai
    file. The DeepMimic clips land on the Bandai skeleton within the residual bound (recorded per clip), the IK
    beats its warm start, hands and feet follow DeepMimic's (scaled), the feet are on the floor, the bones
    keep Bandai's lengths and the kick is still a kick."""
    from pomp_jax.motion.canonical import canonicalize, resample
    from pomp_jax.motion.dataset import PreparedDataset, prepare
    from pomp_jax.motion.deepmimic import read_deepmimic
    from pomp_jax.motion.types import Clip

    (name, data), = first_tar_members(data_root / "bandai-namco" / "bandai-namco-2.tar.xz", 1)
    bandai = tmp_path / "bandai" / name
    bandai.parent.mkdir()
    bandai.write_bytes(data)
    root = data_root / "deepmimic"
    motions = tmp_path / "dm" / "motions"
    motions.mkdir(parents=True)
    for n in ("kick", "jog"):
        (motions / f"humanoid3d_{n}.txt").write_bytes((root / "motions" / f"humanoid3d_{n}.txt").read_bytes())
    character = root / "characters" / "humanoid3d.txt"
    out = tmp_path / "mix"
    s = prepare([bandai, motions], out, progress=False, onto=bandai, deepmimic_character=character)
    assert s.written == 3 and not s.failed
    ds = PreparedDataset(out)
    m = ds.manifest
    assert m["skeleton"]["names"][:2] == ["joint_Root", "Hips"] and len(m["skeleton"]["names"]) == 22
    assert "retarget" not in m["clips"][bandai.stem]
    assert {"kick", "jog", "raise-up-both-hands"} <= set(ds.vocab["content"])
    assert m["stages"]["prepare"]["retargeted"] == 2
    for n in ("humanoid3d_kick", "humanoid3d_jog"):
        rt = m["clips"][n]["retarget"]
        assert rt["map"] == "humanoid3d->bandai22" and rt["source_joints"] == 15 and rt["onto"] == str(bandai)
        assert rt["residual_mm"]["mean"] < RESIDUAL_MEAN_MM and rt["residual_mm"]["max"] < RESIDUAL_MAX_MM, rt
        assert rt["residual_mm"]["mean"] < 0.75 * rt["warm_start_mm"], rt
        assert 0.85 < rt["scale"] < 1.0, rt  # DeepMimic's character is ~7 % taller along the mapped chain

    # the kick on the Bandai skeleton against DeepMimic's own points
    rt = m["clips"]["humanoid3d_kick"]["retarget"]
    src = resample(canonicalize(read_deepmimic(motions / "humanoid3d_kick.txt", character), forward="+x"), 60.0)
    arrays = ds.clip("humanoid3d_kick", ["local_rotations", "local_translations"])
    sk = ds.skeleton()
    out_clip = Clip(sk, arrays["local_rotations"], arrays["local_translations"], 60.0)
    smap = onto.find_map(src.skeleton, sk)
    gr, gp = fk_clip_full(src)
    pts = onto.source_points(gr, gp, src.skeleton, smap) * rt["scale"]
    got = fk_clip_full(out_clip)[1][:, [sk.index(n) for n in smap.targets]]
    assert got.shape[0] == pts.shape[0]
    dy = np.median((got - pts)[..., 1])   # the retargeted clip is grounded again
    for n in ("Hand_L", "Hand_R", "Foot_L", "Foot_R"):
        k = smap.targets.index(n)
        err = np.linalg.norm(got[:, k] - pts[:, k] - [0, dy, 0], axis=-1)
        assert np.percentile(err, 95) < 0.04, (n, np.percentile(err, 95))
    feet = got[:, [smap.targets.index("Foot_L"), smap.targets.index("Foot_R")], 1]
    assert np.ptp(feet, axis=0).max() > 0.3     # a foot rises for the kick
    toes = got[:, [smap.targets.index("Toes_L"), smap.targets.index("Toes_R")], 1]
    assert abs(toes.min()) < 0.02               # on the floor
    ref = onto.load_reference(bandai)
    lengths = np.linalg.norm(out_clip.translations[:, 2:], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(ref.translations[2:], axis=-1),
                                                        lengths.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(out_clip.rotations, axis=-1), 1.0, atol=1e-5)


def test_a_dataset_reference_is_its_first_walk(tmp_path):
    """`--onto DATASET` takes a standing frame: the first clip labelled walk*, not the first name."""
    from pomp_jax.motion.bvh import write_bvh
    from pomp_jax.motion.dataset import PreparedDataset, prepare
    from pomp_jax.motion.synthetic import synthetic_walk

    src = tmp_path / "src"
    src.mkdir()
    for name in ("raise-up_normal_001", "walk_normal_002"):
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=0.5, name=name))
    prepare(src, tmp_path / "ds", progress=False)
    assert onto.reference_clip_name(PreparedDataset(tmp_path / "ds")) == "walk_normal_002"
    assert onto.load_reference(tmp_path / "ds").source.endswith(":walk_normal_002")

"""Training pairs of the kinematic module: layout sizes, frame alignment (x from i-1, y from i), sources,
missing phase slots, normalisation, PFNN phase."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.kinematic import data as kd
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare, split_of
from pomp_jax.motion.layout import split
from pomp_jax.motion.synthetic import synthetic_walk

C = 2   # phase channels of the fake phase slots


def pick_names(n_train: int = 2, n_val: int = 1) -> list[str]:
    """Bandai-style names whose hash split gives n_train training and n_val validation clips."""
    tr, va = [], []
    for k in range(500):
        nm = f"walk_{'normal' if k % 2 else 'happy'}_{k:03d}"
        s = split_of(nm, (0.8, 0.1))
        if s == "train" and len(tr) < n_train:
            tr.append(nm)
        elif s == "val" and len(va) < n_val:
            va.append(nm)
    return tr + va


def fake_phase(ds: PreparedDataset, channels: int = C) -> None:
    """Deterministic, frame-dependent phase slots (frame index encoded) for every clip."""
    s = 13
    for j, nm in enumerate(ds.clip_names()):
        f = ds.manifest["clips"][nm]["frames"]
        t = np.arange(f, dtype=np.float32)[:, None]
        pin = np.sin(0.1 * t + np.arange(2 * channels * s)[None] + j).astype(np.float32)
        pout = np.cos(0.1 * t + np.arange(5 * channels * 7)[None] + j).astype(np.float32)
        ds.write_arrays(nm, {"phase_input": pin, "phase_output": pout})
    ds.record_stage("phase", {"fake": True})


def make_dataset(root, names, seconds=3.0, phase=True, channels=C):
    src = root / "src"
    src.mkdir(parents=True, exist_ok=True)
    for i, nm in enumerate(names):
        write_bvh(src / f"{nm}.bvh", synthetic_walk(seconds=seconds, fps=30.0, speed_mps=1.0 + 0.2 * i, name=nm))
    prepare(src, root / "ds", progress=False)
    ds = PreparedDataset(root / "ds")
    if phase:
        fake_phase(ds, channels)
    return ds


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("kdata"), pick_names())


def test_layout_and_pair_sizes(ds):
    lay = kd.layout_for(ds)
    assert (lay.num_joints, lay.phase_channels, lay.trajectory_samples) == (19, C, 13)
    # no impulses yet: N_b is the simulated character's collider count (17 for the synthetic skeleton)
    from pomp_jax.sim.colliders import character_spec
    assert (lay.n_gait, lay.n_style, lay.num_colliders) == (1, 2, len(character_spec(ds.skeleton()).colliders))
    assert lay.num_colliders == 17
    p = kd.build_pairs(ds, "train")
    assert p.x.shape == (len(p), lay.d_x) and p.y.shape == (len(p), lay.d_y)
    assert p.x.dtype == np.float32 and np.isfinite(p.x).all() and np.isfinite(p.y).all()
    assert p.meta["phase"] == "pae" and p.meta["pose_source"] == "mocap" and p.meta["impulses"] == "zeros"
    assert p.meta["trajectory_target"] == "current" and p.meta["layout"]["num_joints"] == 19


def test_frame_alignment_against_the_clip_arrays(ds):
    lay = kd.layout_for(ds)
    p = kd.build_pairs(ds, "train")
    for k, nm in enumerate(p.clips):
        c = ds.clip(nm)
        sel = p.clip_id == k
        i = p.frame[sel]
        wv = c["window_valid"]
        assert (i >= 1).all() and wv[i].all()
        assert len(i) == int(wv[1:].sum())                          # every usable frame is used
        xs, ys = split(p.x[sel], lay.x_slices), split(p.y[sel], lay.y_slices)
        f = len(wv)
        np.testing.assert_array_equal(xs["phase_in"], c["phase_input"][i - 1])
        np.testing.assert_array_equal(xs["root_vel"], c["root_velocity"][i - 1])
        np.testing.assert_array_equal(xs["positions"], c["positions"][i - 1].reshape(len(i), -1))
        np.testing.assert_array_equal(xs["velocities"], c["velocities"][i - 1].reshape(len(i), -1))
        np.testing.assert_array_equal(xs["traj_pos"], c["traj_positions"][i].reshape(len(i), -1))
        np.testing.assert_array_equal(xs["traj_dir"], c["traj_directions"][i].reshape(len(i), -1))
        np.testing.assert_array_equal(xs["terrain"], c["terrain_heights"][i].reshape(len(i), -1))
        assert (xs["impulses"] == 0).all()
        np.testing.assert_array_equal(xs["gait"][:, c["content"][0]], 1.0)
        assert xs["gait"].sum(1).tolist() == [1.0] * len(i) and xs["style"].sum(1).tolist() == [1.0] * len(i)
        assert xs["style"][0, c["style"][0]] == 1.0
        np.testing.assert_array_equal(ys["phase_out"], c["phase_output"][i])
        np.testing.assert_array_equal(ys["positions"], c["positions"][i].reshape(len(i), -1))
        np.testing.assert_array_equal(ys["rot6d"], c["rot6d"][i].reshape(len(i), -1))
        np.testing.assert_array_equal(ys["root_vel"], c["root_velocity"][i])
        np.testing.assert_array_equal(ys["traj_pos"], c["traj_positions"][i][:, 7:].reshape(len(i), -1))
        np.testing.assert_array_equal(ys["traj_dir"], c["traj_directions"][i][:, 7:].reshape(len(i), -1))
        assert f > len(i)
    nxt = kd.build_pairs(ds, "train", kd.PairsConfig(trajectory_target="next"))
    c = ds.clip(nxt.clips[0])
    i = nxt.frame[nxt.clip_id == 0]
    assert c["window_valid"][i + 1].all() and len(nxt) < len(p)
    ys = split(nxt.y[nxt.clip_id == 0], lay.y_slices)
    np.testing.assert_array_equal(ys["traj_pos"], c["traj_positions"][i + 1][:, 7:].reshape(len(i), -1))


def test_missing_phase_fails_clearly_unless_no_phase(tmp_path):
    ds = make_dataset(tmp_path, pick_names(1, 0), phase=False)
    with pytest.raises(DatasetError, match="pomp phase.*--no-phase"):
        kd.build_pairs(ds, "train")
    p = kd.build_pairs(ds, "train", kd.PairsConfig(use_phase=False))
    lay = p.layout
    assert p.meta["phase"] == "zeros" and p.meta["pfnn_phase"] == "contacts" and lay.phase_channels == 5
    assert (p.x[:, lay.x_slices["phase_in"]] == 0).all() and (p.y[:, lay.y_slices["phase_out"]] == 0).all()
    with pytest.raises(DatasetError, match="simulate"):
        kd.build_pairs(ds, "train", kd.PairsConfig(use_phase=False, pose_source="sim"))


def test_simulated_poses_and_impulses_are_used_when_present(ds, tmp_path):
    shutil.copytree(ds.path, tmp_path / "ds")
    d2 = PreparedDataset(tmp_path / "ds")
    for nm in d2.clip_names():
        c = d2.clip(nm, ["positions", "velocities"])
        f = len(c["positions"])
        d2.write_arrays(nm, {"sim_positions": c["positions"] + 1.0, "sim_velocities": c["velocities"] - 1.0,
                             "impulses": np.full((f, 4, 3), 0.5, np.float32)})
    lay = kd.layout_for(d2)
    assert lay.num_colliders == 4
    p = kd.build_pairs(d2, "train")
    assert p.meta["pose_source"] == "sim" and p.meta["impulses"] == "dataset"
    c = d2.clip(p.clips[0])
    i = p.frame[p.clip_id == 0]
    xs = split(p.x[p.clip_id == 0], lay.x_slices)
    ys = split(p.y[p.clip_id == 0], lay.y_slices)
    np.testing.assert_array_equal(xs["positions"], c["sim_positions"][i - 1].reshape(len(i), -1))
    np.testing.assert_array_equal(xs["velocities"], c["sim_velocities"][i - 1].reshape(len(i), -1))
    np.testing.assert_array_equal(ys["positions"], c["positions"][i].reshape(len(i), -1))   # mocap target
    assert (xs["impulses"] == 0.5).all()
    m = kd.build_pairs(d2, "train", kd.PairsConfig(pose_source="mocap"))
    assert m.meta["pose_source"] == "mocap"
    np.testing.assert_array_equal(split(m.x[m.clip_id == 0], lay.x_slices)["positions"],
                                  c["positions"][i - 1].reshape(len(i), -1))
    # a model for rollouts without a simulator: the mocap's poses and no impulses
    k = kd.build_pairs(d2, "train", kd.PairsConfig(pose_source="mocap", impulses="zeros"))
    assert k.meta["impulses"] == "zeros" and (split(k.x, lay.x_slices)["impulses"] == 0).all()
    with pytest.raises(PompInputError, match="impulses"):
        kd.PairsConfig(impulses="replay")


def test_normalisation_round_trip_and_floor(ds):
    p = kd.build_pairs(ds, "train")
    norm = kd.normalisation(p.x, p.y, std_floor=1e-2, chunk=37)
    ref_std = p.x.astype(np.float64).std(0)
    np.testing.assert_allclose(norm["x_mean"], p.x.astype(np.float64).mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm["x_std"], np.maximum(ref_std, 1e-2), rtol=1e-5, atol=1e-6)
    assert norm["x_std"].min() >= 1e-2                                        # zero impulses, one-hot gait
    xn = kd.normalise(p.x, norm["x_mean"], norm["x_std"])
    live = ref_std > 1e-2
    np.testing.assert_allclose(xn[:, live].mean(0), 0.0, atol=1e-4)
    np.testing.assert_allclose(xn[:, live].std(0), 1.0, atol=1e-3)
    np.testing.assert_allclose(kd.denormalise(xn, norm["x_mean"], norm["x_std"]), p.x, atol=1e-5)
    back = kd.norm_from_meta(kd.norm_to_meta(norm))
    for k in norm:
        np.testing.assert_array_equal(back[k], norm[k])                       # exact through JSON
    y = p.y.copy()
    kd.normalise(y, norm["y_mean"], norm["y_std"], inplace=True)
    np.testing.assert_allclose(y, kd.normalise(p.y, norm["y_mean"], norm["y_std"]), atol=1e-6)


def test_pfnn_phase_from_contacts_and_from_pae():
    f = 100
    left = np.zeros(f, bool)
    right = np.zeros(f, bool)
    for a in (10, 50, 90):
        left[a:a + 10] = True
    for a in (30, 70):
        right[a:a + 10] = True
    ph = kd.pfnn_phase_from_contacts(left, right)
    assert ph[10] == pytest.approx(0.0) and ph[30] == pytest.approx(np.pi) and ph[50] == pytest.approx(0.0)
    assert ph[20] == pytest.approx(np.pi / 2) and ph[60] == pytest.approx(np.pi / 2)
    assert ph[5] == pytest.approx(2 * np.pi - np.pi / 4)                     # extended before the first event
    assert (ph >= 0).all() and (ph < 2 * np.pi).all()
    only_right = kd.pfnn_phase_from_contacts(np.zeros(f, bool), right)      # one foot: a full cycle per step
    assert only_right[30] == pytest.approx(np.pi) and np.cos(only_right[50]) == pytest.approx(1.0)
    one = np.zeros(f, bool)
    one[40:45] = True
    assert (kd.pfnn_phase_from_contacts(one, np.zeros(f, bool)) == 0).all()  # < 2 events: phase 0
    # PAE: dominant channel = largest mean amplitude; angle at the centre sample
    from pomp_jax.motion.layout import MotionLayout
    lay = MotionLayout(num_joints=3, phase_channels=3)
    ang = np.linspace(0, 6, 40)
    pe = np.zeros((40, 13, 3, 2))
    pe[:, :, 1, 0], pe[:, :, 1, 1] = 2 * np.cos(ang)[:, None], 2 * np.sin(ang)[:, None]
    pe[:, :, 0, 0] = 0.5
    got = kd.pfnn_phase_from_pae(pe.reshape(40, -1), lay)
    np.testing.assert_allclose(got, np.mod(ang, 2 * np.pi), atol=1e-9)


def test_max_clips_takes_an_even_spread():
    names = [f"c{i:02d}" for i in range(10)]
    assert kd.select_clips(names, 3) == ["c00", "c04", "c09"]
    assert kd.select_clips(names, None) == names and kd.select_clips(names, 20) == names

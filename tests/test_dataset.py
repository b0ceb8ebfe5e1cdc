"""The prepare stage: synthetic folders, real clips of every BVH skeleton, resume, failures, reload."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PrepareConfig, PreparedDataset, labels_from_name, prepare, split_of
from pomp_jax.motion.features import PREPARE_KEYS
from pomp_jax.motion.synthetic import synthetic_walk

from conftest import first_tar_members

REPO = Path(__file__).resolve().parents[1]


def _write_clips(folder: Path, n: int = 3) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    names = [f"walk_normal_{i:03d}" for i in range(n)]
    for i, name in enumerate(names):
        write_bvh(folder / f"{name}.bvh", synthetic_walk(seconds=3.0, fps=30.0, speed_mps=1.0 + 0.2 * i, name=name))
    return names


def test_prepare_synthetic_folder_and_reload(tmp_path):
    names = _write_clips(tmp_path / "src")
    (tmp_path / "src" / "broken_bad_001.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    summary = prepare(tmp_path / "src", tmp_path / "out", progress=False)
    assert summary.written == 3 and len(summary.failed) == 1
    assert "broken_bad_001" in summary.failed[0]["source"] and "line" in summary.failed[0]["error"]
    ds = PreparedDataset(tmp_path / "out")
    assert ds.clip_names() == sorted(names)
    assert ds.vocab == {"content": ["walk"], "style": ["normal"]}
    c = ds.clip(names[0])
    assert set(PREPARE_KEYS) <= set(c) and c["positions"].shape == (181, 19, 3)   # 3 s at 60 fps
    assert (c["content"] == 0).all()
    # resampled 30 -> 60 fps, metres, ground at zero: the feet reach y ~ 0, hips ~ 0.95 m
    assert c["root_position"][:, 1].mean() == pytest.approx(0.95, abs=0.1)
    # stats over the training split exist for every float feature
    st = ds.stats()
    assert st["positions"][0].shape == (19 * 3,)
    # a second run skips everything and leaves the files untouched
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "out" / "clips").iterdir()}
    again = prepare(tmp_path / "src", tmp_path / "out", progress=False)
    assert again.skipped == 3 and again.written == 0
    assert before == {p.name: p.stat().st_mtime_ns for p in (tmp_path / "out" / "clips").iterdir()}


def test_prepare_resumes_after_an_interruption(tmp_path):
    _write_clips(tmp_path / "src", 4)
    prepare(tmp_path / "src", tmp_path / "out", progress=False, limit=2)       # "interrupted" after 2 clips
    rest = prepare(tmp_path / "src", tmp_path / "out", progress=False)
    assert rest.skipped == 2 and rest.written == 2
    assert len(PreparedDataset(tmp_path / "out").clip_names()) == 4


def test_prepare_refuses_another_config_in_the_same_folder(tmp_path):
    from pomp_jax.errors import DatasetError
    _write_clips(tmp_path / "src", 1)
    prepare(tmp_path / "src", tmp_path / "out", progress=False)
    with pytest.raises(DatasetError, match="another configuration"):
        prepare(tmp_path / "src", tmp_path / "out", PrepareConfig(target_fps=30.0), progress=False)


def test_split_is_deterministic_and_mirrors_follow_their_source():
    names = [f"clip_{i}" for i in range(400)]
    splits = [split_of(n, (0.8, 0.1)) for n in names]
    assert splits == [split_of(n, (0.8, 0.1)) for n in names]
    share = splits.count("train") / len(splits)
    assert 0.72 < share < 0.88 and "val" in splits and "test" in splits
    assert all(split_of(n + "_mirror", (0.8, 0.1)) == s for n, s in zip(names, splits))


def test_bandai_labels_from_names():
    assert labels_from_name("dataset-2_walk-turn-left_elderly_012") == {"content": "walk-turn-left",
                                                                         "style": "elderly"}
    assert labels_from_name("131_01") == {}


def test_missing_dataset_is_named(tmp_path):
    from pomp_jax.errors import DatasetError
    with pytest.raises(DatasetError, match="pomp prepare"):
        PreparedDataset(tmp_path)


@pytest.mark.realdata
def test_prepare_real_clips_of_every_bvh_skeleton_and_reload(data_root, tmp_path):
    sources = {
        "bandai1": (first_tar_members(data_root / "bandai-namco" / "bandai-namco-1.tar.xz", 2), None),
        "cmu31": ([(p.name, p.read_bytes()) for p in sorted((data_root / "cmu" / "cmu31-120fps").glob("131_0*.bvh"))[:1]], None),
        "daz43": ([(p.name, p.read_bytes()) for p in sorted((data_root / "cmu" / "daz43-60fps").glob("*.bvh"))[:1]], 60.0),
    }
    for key, (members, fps_override) in sources.items():
        src = tmp_path / key
        src.mkdir()
        for name, data in members:
            (src / name).write_bytes(data)
        out = tmp_path / f"{key}-out"
        summary = prepare(src, out, PrepareConfig(fps_override=fps_override), progress=False)
        assert summary.failed == [] and summary.written == len(members), key
        ds = PreparedDataset(out)
        for name in ds.clip_names():
            c = ds.clip(name)
            for k in PREPARE_KEYS:
                assert np.all(np.isfinite(c[k].astype(np.float64))), (key, k)
            # a human: hips between 0.6 and 1.3 m above the ground, feet touching it
            hips = c["root_position"][:, 1]
            assert 0.6 < np.median(hips) < 1.3, (key, np.median(hips))
            assert c["contacts"].mean() > 0.05, key
        # reload identically: a second loader gives the same arrays
        a = PreparedDataset(out).load(["positions", "velocities", "traj_positions"])
        b = PreparedDataset(out).load(["positions", "velocities", "traj_positions"])
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_later_stages_add_arrays_and_record_themselves(tmp_path):
    from pomp_jax.errors import DatasetError
    names = _write_clips(tmp_path / "src", 1)
    prepare(tmp_path / "src", tmp_path / "out", progress=False)
    ds = PreparedDataset(tmp_path / "out")
    f = ds.manifest["clips"][names[0]]["frames"]
    ds.write_arrays(names[0], {"phase_input": np.ones((f, 130), np.float32)})
    ds.record_stage("phase", {"model": "abc"})
    again = PreparedDataset(tmp_path / "out")
    assert again.manifest["stages"]["phase"] == {"model": "abc"}
    assert again.clip(names[0], ["phase_input"])["phase_input"].shape == (f, 130)
    assert again.has_arrays(["phase_input", "positions"]) and not again.has_arrays(["impulses"])
    with pytest.raises(DatasetError, match="expected"):
        ds.write_arrays(names[0], {"bad": np.zeros((f + 1, 2))})


def test_label_map_and_label_pattern(tmp_path):
    from pomp_jax.errors import PompInputError
    from pomp_jax.motion.dataset import read_label_map
    src = tmp_path / "src"
    src.mkdir()
    for name in ("subject1-jog-a", "subject2-walk-b"):
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=2.0, fps=30.0, name=name))
    cfg = PrepareConfig(label_pattern=r"^subject\d+-(?P<content>[a-z]+)-(?P<style>[a-z]+)$")
    (tmp_path / "labels.json").write_text(json.dumps({"subject2-walk-b": {"style": "proud"}}))
    prepare(src, tmp_path / "out", cfg, progress=False, label_map=read_label_map(tmp_path / "labels.json"))
    ds = PreparedDataset(tmp_path / "out")
    assert ds.manifest["clips"]["subject1-jog-a"]["labels"] == {"content": "jog", "style": "a"}
    assert ds.manifest["clips"]["subject2-walk-b"]["labels"] == {"content": "walk", "style": "proud"}
    (tmp_path / "bad.json").write_text('{"clip": {"mood": "x"}}')
    with pytest.raises(PompInputError, match="bad.json.*clip.*unknown label"):
        read_label_map(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text('{"clip": ')
    with pytest.raises(PompInputError, match="broken.json:1"):
        read_label_map(tmp_path / "broken.json")


@pytest.mark.realdata
def test_real_clip_velocities_and_trajectory_edges(data_root, tmp_path):
    """On real clips of every BVH skeleton: velocities are finite differences of the world positions seen
    from the root frame, and trajectory windows clamp at the clip edges."""
    from pomp_jax.motion.dataset import SourceItem, clip_features, load_canonical_clip
    from pomp_jax.motion.features import rotate_y
    from pomp_jax.motion.skeleton import fk_clip

    from pomp_jax.motion.features import FeatureConfig

    items = [(SourceItem(n, f"bandai1:{n}", d), None)
             for n, d in first_tar_members(data_root / "bandai-namco" / "bandai-namco-1.tar.xz", 1)]
    for rel, fps in (("cmu/cmu31-120fps/131_01.bvh", None), ("cmu/daz43-60fps/08_04_60fps.bvh", 60.0)):
        p = data_root / rel
        items.append((SourceItem(p.stem, str(p), p.read_bytes()), fps))
    for item, fps in items:
        cfg = PrepareConfig(fps_override=fps)
        clip = load_canonical_clip(item, cfg)
        feats = clip_features(clip, cfg)
        world = fk_clip(clip).astype(np.float64)
        yaw = feats["root_yaw"].astype(np.float64)
        fd = rotate_y((world[1:] - world[:-1]) * clip.fps, -yaw[1:, None])
        np.testing.assert_allclose(feats["velocities"][1:], fd, atol=1e-3, err_msg=item.name)
        pos = rotate_y(world - feats["root_position"][:, None] * np.array([1, 0, 1]), -yaw[:, None])
        np.testing.assert_allclose(feats["positions"], pos, atol=1e-4, err_msg=item.name)
        f = len(yaw)
        half = int(FeatureConfig().sample_offsets(clip.fps)[-1])
        assert not feats["window_valid"][:half].any() and feats["window_valid"][half:f - half].all()
        np.testing.assert_allclose(feats["traj_positions"][0, :7], 0.0, atol=1e-5)
        np.testing.assert_allclose(feats["traj_positions"][-1, 6:], 0.0, atol=1e-5)
        # the window's centre sample is the frame itself, facing forward
        np.testing.assert_allclose(feats["traj_directions"][:, 6], [[0.0, 1.0]] * f, atol=1e-5)



def test_two_shards_then_the_merge_equal_one_unsharded_run(tmp_path):
    """`pomp prepare --shard 0/2` and `--shard 1/2` at once into one folder (two threads), then the plain
    command merges: the manifest, every clip's arrays and the statistics equal a one-machine run's exactly."""
    import threading

    from pomp_jax.motion.shards import Shard, read_records

    names = _write_clips(tmp_path / "src", 5)
    (tmp_path / "src" / "broken_bad_001.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    cfg = PrepareConfig(mirror=True)
    one = prepare(tmp_path / "src", tmp_path / "one", cfg, progress=False)
    out = tmp_path / "sharded"
    errors = []

    def run(k):
        try:
            prepare(tmp_path / "src", out, cfg, progress=False, shard=Shard(k, 2))
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors and not (out / "manifest.json").exists()
    records = [r for _, r in read_records(out, "prepare")]
    assert [r["shard"] for r in records] == [[0, 2], [1, 2]] and all(r["complete"] for r in records)
    shares = [set(r["clips"]) for r in records]
    one_names = set(PreparedDataset(tmp_path / "one").clip_names())
    assert len(one_names) == 2 * len(names)                                   # the clips and their mirrors
    assert all(shares) and not shares[0] & shares[1] and shares[0] | shares[1] == one_names
    merged = prepare(tmp_path / "src", out, cfg, progress=False)
    assert merged.written == 0 and merged.skipped == len(names) and len(merged.failed) == len(one.failed) == 1
    assert len(merged.merged_shards) == 2 and not merged.incomplete_shards and not read_records(out, "prepare")
    a, b = PreparedDataset(tmp_path / "one"), PreparedDataset(out)
    assert json.dumps(a.manifest) == json.dumps(b.manifest)                   # same records, same order
    for n in a.clip_names():
        ca, cb = a.clip(n), b.clip(n)
        assert sorted(ca) == sorted(cb)
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=f"{n}/{k}")
    sa, sb = a.stats(), b.stats()
    assert sorted(sa) == sorted(sb)
    for k in sa:
        np.testing.assert_array_equal(sa[k][0], sb[k][0])
        np.testing.assert_array_equal(sa[k][1], sb[k][1])
    files = [sorted(p.name for p in (d / "clips").iterdir()) for d in (tmp_path / "one", out)]
    assert files[0] == files[1]


def test_the_merge_prepares_what_a_shard_left_undone(tmp_path):
    from pomp_jax.motion.shards import Shard

    _write_clips(tmp_path / "src", 4)
    one = prepare(tmp_path / "src", tmp_path / "one", progress=False)
    half = prepare(tmp_path / "src", tmp_path / "out", progress=False, shard=Shard(0, 2))   # shard 1 never ran
    merged = prepare(tmp_path / "src", tmp_path / "out", progress=False)
    assert half.written + merged.written == one.written == 4 and merged.skipped == half.written
    a, b = PreparedDataset(tmp_path / "one"), PreparedDataset(tmp_path / "out")
    assert json.dumps(a.manifest) == json.dumps(b.manifest)

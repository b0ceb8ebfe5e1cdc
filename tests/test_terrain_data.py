"""`pomp terrain`: procedural terrains laid under flat synthetic walks (feet on the surface, contacts, split and
labels kept, features, resume, bad config, unreachable terrain), the replay on a laid terrain, PFNN's patch
fitting on a walk that steps up onto a platform and down again, and the pipeline's terrain stages."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from pomp_jax.cli import main
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare, split_of
from pomp_jax.motion.features import foot_joints, root_frame_to_world
from pomp_jax.motion.foot_ik import adapt_clip
from pomp_jax.motion.skeleton import forward_kinematics
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.motion.types import Clip
from pomp_jax.sim.dataset_sim import clip_terrains, clip_terrain, simulate_dataset
from pomp_jax.sim.replayer import SimulateConfig
from pomp_jax.sim.terrain import surface_heights
from pomp_jax.sim.terrain_data import lay_dataset_terrain, lay_variant
from pomp_jax.sim.terrain_fit import terrain_library
from pomp_jax.sim.terrain_lay import LAY_KINDS, TerrainDataConfig, footprints, load_terrain_data_config
from pomp_jax.sim.terrain_place import PlacedTerrain

TOL = 0.02                 # m, the default tolerance_m


def _names_by_split() -> dict[str, str]:
    """One Bandai-style walk name per split (the split is a hash of the name)."""
    out: dict[str, str] = {}
    i = 0
    while len(out) < 3:
        n = f"walk_normal_{i:03d}"
        out.setdefault(split_of(n, (0.8, 0.1)), n)
        i += 1
    return out


@pytest.fixture(scope="module")
def flat_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("terrain_data")
    src = root / "src"
    src.mkdir()
    for split, name in _names_by_split().items():
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=3.0, fps=30.0, speed_mps=1.0, name=name))
    prepare(src, root / "ds", progress=False)
    return root / "ds"


@pytest.mark.parametrize("kind", LAY_KINDS)
def test_each_kind_puts_the_stance_feet_on_the_surface(flat_ds, kind):
    ds = PreparedDataset(flat_ds)
    name = sorted(ds.clip_names())[0]
    out = lay_variant(ds, name, 0, TerrainDataConfig(kinds=(kind,)), [0, 1, 0])
    assert len(out) == 4, out
    vname, feats, placed, summ = out
    assert vname == f"{name}~{kind}0" and placed.kind == kind
    assert summ["stance_mm"]["max"] <= TOL * 1000 and summ["swing_clearance_min_mm"] >= -TOL * 1000, summ
    # the adapted motion's stance foot joints sit on the surface at their original height above the sole
    src = ds.clip(name, ["contacts", "local_rotations", "local_translations"])
    sk = ds.skeleton()
    feet = foot_joints(sk)
    c = src["contacts"] > 0.5
    gp0 = forward_kinematics(sk, src["local_rotations"], src["local_translations"])[1][:, feet]
    gp1 = forward_kinematics(sk, feats["local_rotations"], feats["local_translations"])[1][:, feet]
    h = surface_heights(placed.world(), gp1[..., [0, 2]])
    err = np.abs(gp1[..., 1] - h - gp0[..., 1])[c]
    assert err.max() <= TOL, (kind, err.max())
    assert np.ptp(h[c]) > 0.015, "the stance feet stand at different heights on a non-flat terrain"
    # contacts are the source's; the terrain columns carry this terrain
    np.testing.assert_array_equal(feats["contacts"], src["contacts"])
    assert np.abs(feats["terrain_heights"]).max() > 0.01
    assert feats["positions"].shape == ds.clip(name, ["positions"])["positions"].shape
    # the root frame stands on the surface under the root (PFNN's convention), so the stance feet keep
    # their flat-ground heights in it, and the world positions come back from it
    root_xz = feats["root_position"][:, [0, 2]]
    np.testing.assert_allclose(feats["ground_height"], surface_heights(placed.world(), root_xz), atol=1e-6)
    assert np.ptp(feats["ground_height"]) > 0.015
    flat_pos = ds.clip(name, ["positions"])["positions"]
    step = np.abs(h - feats["ground_height"][:, None])                 # surface under the foot vs the root
    assert np.all(np.abs(feats["positions"][..., feet, 1] - flat_pos[..., feet, 1])[c] <= step[c] + TOL)
    world = root_frame_to_world(feats["positions"], feats["root_position"], feats["root_yaw"],
                                feats["ground_height"])
    np.testing.assert_allclose(world, forward_kinematics(sk, feats["local_rotations"],
                                                         feats["local_translations"])[1], atol=1e-4)


def test_stage_keeps_split_and_labels_resumes_and_refreshes_stats(flat_ds, tmp_path):
    import shutil

    path = tmp_path / "ds"
    shutil.copytree(flat_ds, path)
    stats0 = PreparedDataset(path).stats()["positions"][0].copy()
    cfg = TerrainDataConfig(variants=2, seed=3)
    s = lay_dataset_terrain(path, cfg, progress=False)
    assert s.written + len(s.skipped) == 6 and s.written >= 4, s.skipped
    ds = PreparedDataset(path)
    recs = ds.manifest["clips"]
    laid = [n for n, r in recs.items() if r.get("origin") == "terrain"]
    assert len(laid) == s.written
    splits = set()
    for n in laid:
        base = recs[n]["base"]
        assert n.startswith(base + "~")
        assert recs[n]["split"] == recs[base]["split"] and recs[n]["labels"] == recs[base]["labels"]
        splits.add(recs[n]["split"])
        assert recs[n]["terrain"]["origin"] == "laid"
        np.testing.assert_array_equal(ds.clip(n, ["contacts"])["contacts"], ds.clip(base, ["contacts"])["contacts"])
    assert splits == {"train", "val", "test"}
    stage = ds.manifest["stages"]["terrain_data"]
    assert stage["hash"] and stage["config"]["variants"] == 2 and len(stage["variants"]) == s.written
    v = next(iter(stage["variants"].values()))
    assert {"base", "kind", "seed", "params", "ik"} <= set(v) and v["ik"]["stance_mm"]["max"] <= 20
    # stats now include the laid training clips
    assert not np.allclose(ds.stats()["positions"][0], stats0)
    # the simulator reads the laid terrain from the same per-clip records as fitted ones
    terrains, _ = clip_terrains(ds)
    assert set(laid) <= set(terrains) and clip_terrain(terrains[laid[0]], None) is not None
    # resume: nothing redone; another config is refused unless replaced
    again = lay_dataset_terrain(path, cfg, progress=False)
    assert again.written == 0 and again.skipped_done == 6
    with pytest.raises(DatasetError, match="--replace"):
        lay_dataset_terrain(path, TerrainDataConfig(variants=1, seed=4), progress=False)
    other = lay_dataset_terrain(path, TerrainDataConfig(variants=1, seed=4, kinds=("slope",)), replace=True,
                                progress=False)
    assert other.removed == len(laid) and other.written == 3
    assert all(n.endswith("~slope0") for n, r in PreparedDataset(path).manifest["clips"].items()
               if r.get("origin") == "terrain")


def test_unreachable_riser_is_skipped_and_reported(flat_ds, tmp_path, capsys):
    import shutil

    path = tmp_path / "ds"
    shutil.copytree(flat_ds, path)
    cfg = TerrainDataConfig(kinds=("step",), riser_m=(1.0, 1.0), down_share=0.0)      # past the config's range
    s = lay_dataset_terrain(path, cfg, progress=False)
    assert s.written == 0 and len(s.skipped) == 3
    assert all("IK cannot reach the surface" in r for _, r in s.skipped), s.skipped
    ds = PreparedDataset(path)
    assert not [n for n, r in ds.manifest["clips"].items() if r.get("origin") == "terrain"]
    assert len(ds.manifest["stages"]["terrain_data"]["skipped"]) == 3


def test_bad_config_names_the_field_and_the_file(tmp_path, flat_ds, capsys):
    cases = {"slope_deg": [5, 25], "riser_m": [0.02, 0.1], "kinds": ["stairs", "lava"], "variants": 0,
             "tread_m": [0.1], "flight_risers": [1.5, 2], "colour": "red"}
    for fld, value in cases.items():
        f = tmp_path / f"bad_{fld}.json"
        f.write_text(json.dumps({fld: value}))
        with pytest.raises(PompInputError) as e:
            load_terrain_data_config(f)
        assert e.value.field == fld and str(f) in str(e.value), str(e.value)
    f = tmp_path / "bad_riser.json"
    f.write_text(json.dumps({"riser_m": [0.1, 0.5]}))
    assert main(["terrain", str(flat_ds), "--config", str(f), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "bad_riser.json" in err and "riser_m" in err and "0.3" in err
    assert load_terrain_data_config(_example()).variants == 1


def _example():
    from pathlib import Path
    return Path(__file__).resolve().parents[1] / "examples" / "terrain.json"


def test_simulate_replays_a_laid_clip_on_its_terrain(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    write_bvh(src / "walk_normal_000.bvh", synthetic_walk(seconds=2.0, fps=30.0, speed_mps=1.0,
                                                          name="walk_normal_000"))
    prepare(src, tmp_path / "ds", progress=False)
    cfg = tmp_path / "t.json"
    cfg.write_text(json.dumps({"kinds": ["step"], "riser_m": [0.2, 0.2], "down_share": 0.0}))
    assert main(["terrain", str(tmp_path / "ds"), "--config", str(cfg), "--no-progress"]) == 0
    assert main(["simulate", str(tmp_path / "ds"), "--retarget-steps", "0", "--controller", "pd", "--root-bound", "1",
                 "--no-fit-feet", "--no-progress"]) == 0                  # the assisted PD: fast, tested here
    ds = PreparedDataset(tmp_path / "ds")
    v = "walk_normal_000~step0"
    rec = ds.manifest["stages"]["simulate"]["clips"][v]
    assert rec["terrain"].startswith("step:") and rec["failures"] <= 5, rec   # tracking is the controller's job
    feet = foot_joints(ds.skeleton())
    world = PlacedTerrain.from_record(ds.manifest["clips"][v]["terrain"]).world()
    a = ds.clip(v, ["sim_positions", "contacts", "root_position", "root_yaw", "ground_height"])
    flat = ds.clip("walk_normal_000", ["sim_positions", "contacts"])
    c = a["contacts"] > 0.5
    # root frame (on the surface under the root) -> world, laid on the mocap's root path
    w = root_frame_to_world(a["sim_positions"], a["root_position"], a["root_yaw"], a["ground_height"])[:, feet]
    h = surface_heights(world, w[..., [0, 2]])
    up = c & (h > 0.15)
    assert up.sum() > 10, "some stance frames stand on the step"
    assert w[..., 1][up].mean() > 0.18                             # on the raised surface, not at y = 0
    stance_flat = flat["sim_positions"][:, feet][..., 1][flat["contacts"] > 0.5].mean()
    assert np.abs((w[..., 1] - h)[up].mean() - stance_flat) < 0.03


def test_fit_finds_a_platform_stepped_onto_and_off(tmp_path):
    """A walk adapted onto a 0.15 m platform (up, along, down) is fitted by `pomp terrain --fit` to a non-flat
    patch with a small contact residual, its terrain features are non-zero and its root frame stands on it."""
    flat = tmp_path / "flat"
    flat.mkdir()
    write_bvh(flat / "walk_normal_000.bvh", synthetic_walk(seconds=4.0, fps=30.0, speed_mps=1.0,
                                                           name="walk_normal_000"))
    prepare(flat, tmp_path / "flat_ds", progress=False)
    ds0 = PreparedDataset(tmp_path / "flat_ds")
    a = ds0.clip("walk_normal_000", ["local_rotations", "local_translations", "contacts"])
    sk = ds0.skeleton()
    clip = Clip(sk, a["local_rotations"].astype(np.float64), a["local_translations"].astype(np.float64), ds0.fps,
                name="walk_normal_000")
    feet = foot_joints(sk)
    fp = forward_kinematics(sk, clip.rotations, clip.translations)[1][:, feet]
    contacts = a["contacts"]
    patch = next(p for p in terrain_library() if p.kind == "updown" and abs(p.config.stair_height - 0.15) < 1e-9)
    z = footprints(fp[..., [0, 2]], contacts, [[0, 1], [2, 3]], 0.0, np.zeros(2), 0.06).z
    start = next(s for s in np.arange(1.0, 3.0, 0.01)
                 if not np.any((z[:, 0] < s) & (z[:, 1] > s)) and not np.any((z[:, 0] < s + 1) & (z[:, 1] > s + 1)))
    placed = PlacedTerrain("updown", 0, patch.config, 0.0, (0.0, 0.0, float(start)))
    world = placed.world()
    res = adapt_clip(clip, contacts, feet, lambda xz: surface_heights(world, xz))
    assert np.nanmax(res.stance_error) < TOL
    assert np.ptp(surface_heights(world, fp[..., [0, 2]])[contacts > 0.5]) > 0.14     # up onto it and down again
    src = tmp_path / "src"
    src.mkdir()
    write_bvh(src / "walk_normal_000.bvh", Clip(sk, res.clip.rotations, res.clip.translations * 100.0, clip.fps,
                                                name=clip.name))
    prepare(src, tmp_path / "ds", progress=False)
    ds = PreparedDataset(tmp_path / "ds")
    # prepare's height-threshold contacts miss the raised feet: the contacts of the motion's own timing
    assert ds.manifest["clips"]["walk_normal_000"]["frames"] == len(contacts)
    ds.write_arrays("walk_normal_000", {"contacts": contacts})
    keys = ["positions", "root_position", "root_yaw"]
    before = root_frame_to_world(*(ds.clip("walk_normal_000", keys)[k] for k in keys))
    assert main(["terrain", str(tmp_path / "ds"), "--fit", "--no-progress"]) == 0
    ds = PreparedDataset(tmp_path / "ds")
    # the root frame moves onto the fitted surface; the motion in the world stays where it was
    after = ds.clip("walk_normal_000", keys + ["ground_height"])
    assert np.ptp(after["ground_height"]) > 0.1
    np.testing.assert_allclose(root_frame_to_world(*(after[k] for k in keys + ["ground_height"])), before, atol=1e-4)
    fit = ds.manifest["stages"]["terrain"]["clips"]["walk_normal_000"]
    assert fit["kind"] != "flat" and fit["rms_mm"] < 10.0, fit
    assert ds.manifest["clips"]["walk_normal_000"]["terrain"]["origin"] == "fitted"
    assert np.abs(ds.clip("walk_normal_000", ["terrain_heights"])["terrain_heights"]).max() > 0.1


def test_pipeline_runs_the_terrain_stages_after_prepare_and_before_simulate():
    from pomp_jax.pipeline import add_pipeline_arguments, stage_commands

    p = argparse.ArgumentParser()
    add_pipeline_arguments(p)
    args = p.parse_args(["src", "out", "--onto-sources", "g.txt", "--fit-terrain", "--terrain-data", "t.json"])
    cmds = stage_commands(args)
    order = [s for s, _ in cmds]
    assert order[:5] == ["prepare", "prepare-onto", "fit-terrain", "terrain-data", "simulate"]
    d = dict(cmds)
    assert d["terrain-data"] == ["terrain", "out", "--config", "t.json"]
    assert d["fit-terrain"] == ["terrain", "out", "--fit"]
    plain = [s for s, _ in stage_commands(p.parse_args(["src", "out"]))]
    assert "terrain-data" not in plain and "fit-terrain" not in plain


def test_evaluation_compares_with_recorded_clips_only(flat_ds, tmp_path):
    """Terrain variants train the model; the evaluation's controls, foot rest heights and FMD reference come
    from the recorded clips of the split (a variant climbs stairs that the evaluated terrain need not have)."""
    import shutil

    from pomp_jax.eval.clips import recorded_clips, select_eval_clips

    path = tmp_path / "ds"
    shutil.copytree(flat_ds, path)
    lay_dataset_terrain(path, TerrainDataConfig(variants=1, seed=3), progress=False)
    ds = PreparedDataset(path)
    for split in ("train", "val", "test"):
        every = ds.clip_names(split)
        assert any("~" in n for n in every), split
        assert recorded_clips(ds, split) == [n for n in every if "~" not in n]
        assert set(select_eval_clips(ds, split, None)) == set(recorded_clips(ds, split))
    # a variant's root frame stands on its surface: its ground_height is read where present, skipped where not
    v = next(n for n in ds.clip_names() if "~" in n)
    assert "ground_height" in ds.clip(v, ["positions"], optional=("ground_height",))
    assert "ground_height" not in ds.clip(recorded_clips(ds, None)[0], ["positions"], optional=("ground_height",))

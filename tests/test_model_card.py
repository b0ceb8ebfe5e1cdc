"""``pomp pack`` and model.json's ``source`` written by code (``model_card``, ``motion.licences``,
``provenance.record_run``): the data's collections and licence, the pipeline's command, the training run, the code."""

from __future__ import annotations

import json

from pomp_jax.bundle import load_bundle
from pomp_jax.checkpoint import load_meta
from pomp_jax.cli import main
from pomp_jax.eval.smoke import smoke_dataset, untrained_checkpoint
from pomp_jax.motion.licences import dataset_licences
from pomp_jax.provenance import read_runs, record_run


def _manifest(**clips):
    return {"clips": {n: {"source": s, **({"origin": "perturb"} if n.startswith("perturb") else {})}
                      for n, s in clips.items()}}


def test_licences_follow_the_clips_collections():
    both = dataset_licences(_manifest(**{"dataset-2_walk_normal_001": "/tmp/dsrc/dataset-2_walk_normal_001.bvh",
                                         "humanoid3d_getup_faceup": "../shared/data/deepmimic/motions/x.txt",
                                         "perturb_7_0_x": "anything"}))
    assert [(d["collection"], d["clips"]) for d in both["data"]] == [("Bandai-Namco-Research-Motiondataset", 1),
                                                                    ("DeepMimic motions", 1)]
    assert both["license"].startswith("CC BY-NC 4.0 (non-commercial)") and both["unknown_count"] == 0
    mit = dataset_licences(_manifest(g="../shared/data/deepmimic/motions/humanoid3d_kick.txt"))
    assert "MIT" in mit["license"] and "non-commercial" not in mit["license"]
    unknown = dataset_licences(_manifest(a="/home/me/capture/a.bvh", **{"dataset-1_kick_normal_001": "/x/y.bvh"}))
    assert unknown["license"].startswith("unknown") and unknown["unknown_clips"] == ["a"]


def test_pack_writes_model_json_from_the_records(tmp_path):
    ds = smoke_dataset(tmp_path / "smoke")
    ckpt = untrained_checkpoint(ds, "pomp", ds.path / "models" / "pomp-small.npz")
    record_run(ds.path, {"command": "pomp pipeline src out --config small", "code": {"commit": "abc", "dirty": False},
                         "started": "2026-12-18T12:00:00+0000", "stages": {}})
    assert read_runs(ds.path)[-1]["command"] == "pomp pipeline src out --config small"
    out = tmp_path / "model"
    assert main(["pack", str(ds.path), str(out), "--license", "CC0 (synthetic test clips)"]) == 0
    src = json.loads((out / "model.json").read_text())["source"]
    assert src["command"] == "pomp pipeline src out --config small" and src["pipeline_code"]["commit"] == "abc"
    assert src["training"]["parameters"] == load_meta(ckpt)["n_params"]
    assert src["training"]["train_pairs"] == load_meta(ckpt)["pairs"]["pairs"]
    assert set(src["packed_by"]) == {"commit", "dirty", "version"}
    assert src["license"] == "CC0 (synthetic test clips)"          # the synthetic clips are of no known collection
    assert src["unknown_clips"] and src["replay"] == {}             # not simulated
    assert load_bundle(out).kinematic.exists()


def test_the_pipeline_records_its_command_code_and_stages(tmp_path):
    """``pomp pipeline`` writes OUT/pipeline.json after each stage (here with a stand-in for the stages)."""
    import argparse

    from pomp_jax.pipeline import add_pipeline_arguments, cmd_pipeline
    p = argparse.ArgumentParser()
    add_pipeline_arguments(p)
    out = tmp_path / "out"
    args = p.parse_args(["src", str(out), "--skip", "train"])
    args.command_line = f"pomp pipeline src {out} --skip train"
    calls = []

    def fake(argv):
        out.mkdir(exist_ok=True)
        calls.append(argv[0])
        return 0

    args.run_command = fake
    assert cmd_pipeline(args) == 0
    run = read_runs(out)[-1]
    assert run["command"] == args.command_line and "commit" in run["code"]
    assert list(run["stages"])[:2] == ["prepare", "simulate"] and run["stages"]["train"] == {"skipped": True}
    assert run["stages"]["simulate"]["argv"][:2] == ["pomp", "simulate"] and run["stages"]["simulate"]["rc"] == 0
    assert len(read_runs(out)) == 1                       # one run, rewritten after each stage

"""The `pomp` command line: sub-commands, errors as messages (exit 2), the pipeline's stage order."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import pytest

from pomp_jax.cli import COMMANDS, main

REPO = Path(__file__).resolve().parents[1]


def test_every_subcommand_builds_its_arguments():
    for name in COMMANDS:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0, name


def test_prepare_the_shipped_sample_and_report_bad_input(tmp_path, capsys):
    assert main(["prepare", str(REPO / "examples" / "sample-bvh"), str(tmp_path / "ds"), "--no-progress"]) == 0
    assert "3 clips" in capsys.readouterr().out
    assert main(["prepare", str(tmp_path / "missing"), str(tmp_path / "ds2"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "missing" in err and "expected a folder" in err
    with pytest.raises(SystemExit):
        main(["prepare", "a", "b", "--scale", "-1"])
    bad = tmp_path / "labels.json"
    bad.write_text("[1, 2]")
    assert main(["prepare", str(REPO / "examples" / "sample-bvh"), str(tmp_path / "ds3"), "--labels", str(bad),
                 "--no-progress"]) == 2
    assert "labels.json" in capsys.readouterr().err


def test_pipeline_runs_the_stages_in_order_with_shared_flags():
    from pomp_jax.pipeline import STAGES, add_pipeline_arguments, stage_commands

    p = argparse.ArgumentParser()
    add_pipeline_arguments(p)
    args = p.parse_args(["src", "out", "--config", "small", "--limit", "5", "--epochs", "2", "--no-progress"])
    cmds = stage_commands(args)
    assert [s for s, _ in cmds] == [s for s in STAGES if s not in ("prepare-onto", "fit-terrain", "terrain-data",
                                                                   "perturb")]
    assert cmds[0][1][:3] == ["prepare", "src", "out"] and "--limit" in cmds[0][1] and "--mirror" not in cmds[0][1]
    mirrored = dict(stage_commands(p.parse_args(["src", "out", "--mirror", "--onto-sources", "g.txt"])))
    assert "--mirror" in mirrored["prepare"] and "--mirror" in mirrored["prepare-onto"]
    assert cmds[3][1][:3] == ["train-pae", "out", "--align"]
    assert cmds[-1][1][:4] == ["train", "out", "--config", "small"]
    assert all(argv[0] in COMMANDS for _, argv in cmds)


def test_pipeline_optional_stages_onto_and_perturb():
    from pomp_jax.pipeline import STAGES, add_pipeline_arguments, stage_commands

    p = argparse.ArgumentParser()
    add_pipeline_arguments(p)
    args = p.parse_args(["a", "b.tar.xz", "out", "--onto-sources", "g1.txt", "g2.txt", "--perturb", "p.json",
                         "--perturbed-share", "0.25", "--lr", "5e-4", "--workers", "2"])
    cmds = dict(stage_commands(args))
    assert list(cmds) == [s for s in STAGES if s not in ("fit-terrain", "terrain-data")]   # tests/test_terrain_data.py
    assert cmds["prepare"][:4] == ["prepare", "a", "b.tar.xz", "out"]
    assert cmds["prepare-onto"] == ["prepare", "g1.txt", "g2.txt", "out", "--onto", "out"]
    assert cmds["perturb"][-2:] == ["--perturb", "p.json"] and "--workers" in cmds["simulate"]
    assert "--controller" not in cmds["simulate"]                       # the replay: pomp simulate's default, the MPC
    assert "--controller" not in cmds["perturb"]                        # the episodes: the replay's controller
    pd = dict(stage_commands(p.parse_args(["a", "out", "--replay", "pd", "--perturb", "p.json"])))
    for stage in ("simulate", "perturb"):
        c = pd[stage]
        assert c[c.index("--controller"):][:5] == ["--controller", "pd", "--root-bound", "1", "--no-fit-feet"]
    t = cmds["train"]
    assert t[t.index("--perturbed-share") + 1] == "0.25" and float(t[t.index("--lr") + 1]) == 5e-4

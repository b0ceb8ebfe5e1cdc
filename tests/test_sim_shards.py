"""`pomp simulate --shard K/N`: two shards replaying into one dataset folder at once, then the plain command's
merge, give the dataset one unsharded run gives."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare
from pomp_jax.motion.shards import Shard, read_records
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.sim.dataset_sim import SLOTS, simulate_dataset
from pomp_jax.sim.replayer import ASSISTED_PD

REPO = Path(__file__).resolve().parents[1]
FAST = replace(ASSISTED_PD, retarget_steps=0)   # = `pomp simulate --retarget-steps 0` + PD_FLAGS
PD_FLAGS = ["--controller", "pd", "--root-bound", "1", "--no-fit-feet"]


def _close(a, b, path: str = "") -> None:
    """Nested JSON values equal, floats within rel 1e-6 (the stage's sums over clips, taken in another order,
    and its wrench pooled from float32 slots instead of the replay's float64 values)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-6), path
    else:
        assert a == b, path


def test_two_simulate_shards_then_the_merge_equal_one_run(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for i, speed in enumerate((0.8, 1.0, 1.2)):
        name = f"walk_normal_{i:03d}"
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=1.0, fps=30.0, speed_mps=speed, name=name))
    prepare(src, tmp_path / "one", progress=False)
    shutil.copytree(tmp_path / "one", tmp_path / "two")
    names = PreparedDataset(tmp_path / "one").clip_names()
    assert {Shard(0, 2).owns(n) for n in names} == {True, False}            # both shards have work

    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "pomp_jax.cli", "simulate", str(tmp_path / "two"), "--retarget-steps", "0", *PD_FLAGS,
           "--no-progress", "--shard"]
    procs = [subprocess.Popen(cmd + [f"{k}/2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                              cwd=REPO) for k in (0, 1)]
    one = simulate_dataset(tmp_path / "one", FAST, progress=False)           # meanwhile, the one-machine run
    for k, p in enumerate(procs):
        try:
            out, err = p.communicate(timeout=240)
        finally:
            if p.poll() is None:
                p.kill()
        assert p.returncode == 0, f"shard {k}/2 exited with {p.returncode}:\n{err[-3000:]}"
        assert f"shard {k}/2: recorded in" in out

    records = [r for _, r in read_records(tmp_path / "two", "simulate")]
    assert [r["shard"] for r in records] == [[0, 2], [1, 2]]
    assert sorted(n for r in records for n in r["clips"]) == names
    assert "simulate" not in PreparedDataset(tmp_path / "two").manifest["stages"]    # shards leave it alone
    merged = simulate_dataset(tmp_path / "two", FAST, progress=False)
    assert merged.written == 0 and merged.skipped == len(names) == one.written and len(merged.merged_shards) == 2
    assert not read_records(tmp_path / "two", "simulate")

    a, b = PreparedDataset(tmp_path / "one"), PreparedDataset(tmp_path / "two")
    sa, sb = a.manifest["stages"]["simulate"], b.manifest["stages"]["simulate"]
    for n in names:                                                           # each clip's record: exactly
        assert {**sa["clips"][n], "seconds": 0} == {**sb["clips"][n], "seconds": 0}
    timing = ("clips", "seconds_per_frame")                                # wall time differs between runs
    _close({k: v for k, v in sa.items() if k not in timing}, {k: v for k, v in sb.items() if k not in timing})
    assert sa["seconds_per_frame"] > 0 and sb["seconds_per_frame"] > 0
    for n in names:
        ca, cb = a.clip(n), b.clip(n)
        assert sorted(ca) == sorted(cb) and set(SLOTS) <= set(ca)
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=f"{n}/{k}")


def test_perturbed_episodes_in_two_shards_then_the_merge_equal_one_run(tmp_path):
    from pomp_jax.sim.perturb_dataset import perturb_dataset
    from pomp_jax.sim.perturb_replay import BumpDistribution, PerturbConfig

    src = tmp_path / "src"
    src.mkdir()
    for i in range(2):
        name = f"walk_normal_{i:03d}"
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=1.0, fps=30.0, speed_mps=1.0 + 0.2 * i, name=name))
    prepare(src, tmp_path / "one", progress=False)
    shutil.copytree(tmp_path / "one", tmp_path / "two")
    cfg = PerturbConfig(seed=5, episodes=4, contents=("walk",), split=None, getup=False, max_seconds=2.0,
                        bump=BumpDistribution(bodies=(("chest", 1.0), ("spine", 1.0)), impulse_ns=(30.0, 200.0)))
    one = perturb_dataset(tmp_path / "one", cfg, FAST, progress=False)
    parts = [perturb_dataset(tmp_path / "two", cfg, FAST, progress=False, shard=Shard(k, 2)) for k in (0, 1)]
    assert all(p.written for p in parts) and sum(p.written for p in parts) == one.written == 4
    assert "perturb" not in PreparedDataset(tmp_path / "two").manifest["stages"]
    merged = perturb_dataset(tmp_path / "two", cfg, FAST, progress=False)
    assert merged.written == 0 and merged.skipped == 4 and len(merged.merged_shards) == 2
    assert not read_records(tmp_path / "two", "perturb")
    a, b = PreparedDataset(tmp_path / "one"), PreparedDataset(tmp_path / "two")
    assert a.manifest["clips"] == b.manifest["clips"] and a.vocab == b.vocab
    sa, sb = a.manifest["stages"]["perturb"], b.manifest["stages"]["perturb"]
    assert {**sa, "episodes": None} == {**sb, "episodes": None} and sorted(sa["episodes"]) == sorted(sb["episodes"])
    for n in sa["episodes"]:                                                  # each episode's record but its time
        assert {**sa["episodes"][n], "seconds": 0} == {**sb["episodes"][n], "seconds": 0}
    for n in a.clip_names():
        ca, cb = a.clip(n), b.clip(n)
        assert sorted(ca) == sorted(cb)
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=f"{n}/{k}")

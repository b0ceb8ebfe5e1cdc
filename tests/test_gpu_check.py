"""experiments/gpu_check.sh in its CPU smoke mode (tiny sizes): every part runs and lands in the JSON; a spent
time budget skips the parts and still writes the JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _run(out: Path, *extra: str) -> str:
    r = subprocess.run(["bash", str(REPO / "experiments" / "gpu_check.sh"), str(out), "--smoke", *extra],
                       cwd=REPO, capture_output=True, text=True, timeout=600, env={"PYTHON": sys.executable,
                                                                                   "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_smoke_runs_every_part(tmp_path):
    out = tmp_path / "gpu_check.json"
    stdout = _run(out)
    res = json.loads(out.read_text())
    assert res["smoke"] and res["skipped"] == []
    assert [t["batch"] for t in res["mjx_loop"]] == [2, 4]
    assert all(t["character_frames_per_s"] > 0 and t["failed"] >= 0 for t in res["mjx_loop"])
    assert res["train"]["samples_per_s"] > 0 and res["train"]["flops_per_sample"] > 1e5
    assert res["latency"]["mean_ms"] > 0 and res["latency"]["steps"] == 3
    assert "gpu_check.py" in res["run"]["command"] and res["seconds"] > 0
    for needle in ("MJX loop, 2 characters", "MJX loop, 4 characters", "training, small preset", "batch-1 latency"):
        assert needle in stdout


def test_spent_budget_skips_and_writes(tmp_path):
    out = tmp_path / "gpu_check.json"
    _run(out, "--budget-s", "0")
    res = json.loads(out.read_text())
    assert res["skipped"] == ["mjx_loop 2", "mjx_loop 4", "train", "latency"]
    assert res["mjx_loop"] == [] and res["train"] is None and res["latency"] is None

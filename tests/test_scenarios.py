"""experiments/scenarios.py --smoke on a tiny UNTRAINED model folder: the bump, target and terrain scenarios
run end to end through the C MuJoCo host loop and write their JSON and plots."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import numpy as np

from pomp_jax.bundle import write_random_bundle
from pomp_jax.motion.synthetic import synthetic_skeleton

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def test_scenarios_smoke(tmp_path):
    sk = synthetic_skeleton()
    sk = sk.replace(offsets=np.asarray(sk.offsets) * 0.01,
                    end_sites=tuple((p, tuple(v * 0.01 for v in o)) for p, o in sk.end_sites))
    model = write_random_bundle(tmp_path / "model", sk, fps=30.0, phase_channels=2, trajectory_samples=7,
                                pae_window_seconds=1.0, n_gait=2, substeps=8, vocab={"content": ["run", "walk"]},
                                kinematic_changes=dict(n_experts=2, gate_hidden=(8,), expert_hidden=16, d_w=16,
                                                       den_hidden=16, time_dim=8, n_diffusion=50))
    if str(EXPERIMENTS) not in sys.path:
        sys.path.insert(0, str(EXPERIMENTS))
    sc = importlib.import_module("scenarios")
    out = tmp_path / "out"
    assert sc.main(["all", "--smoke", "--model", str(model), "--out", str(out), "--impulses", "0", "300",
                    "--kinds", "flat", "bumps"]) == 0
    bump = json.loads((out / "bump.json").read_text())
    assert [r["impulse_ns"] for r in bump["impulses"]] == [0.0, 300.0]
    assert all(r["outcome"] in ("recovered", "fallen", "got-up") for r in bump["impulses"])
    # the 300 N s push moved its character sideways far more than the unpushed one moved
    lat = [abs(r["lateral_displacement_m"]) for r in bump["impulses"]]
    assert lat[1] > lat[0] + 0.05
    target = json.loads((out / "target.json").read_text())
    assert np.isfinite(target["hand_target_distance_m"]["pulled_mean"])
    terrain = json.loads((out / "terrain.json").read_text())
    assert set(terrain["kinds"]) == {"flat", "bumps"}
    for name in ("bump", "target", "terrain"):
        assert (out / f"{name}.png").exists()

"""ONNX export of a tiny kinematic module: onnxruntime's output equals ``kinematic_apply`` to 1e-4.

The export test needs the optional ``export`` extra (jax2onnx, onnx, onnxruntime) and skips without it; the
Flax-free import check runs always."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import pytest


def test_package_imports_no_flax():
    code = ("import sys, pomp_jax.export, pomp_jax.demo, pomp_jax.render, pomp_jax.outputs, pomp_jax.bundle; "
            "print(sorted(m for m in ('flax', 'jax2onnx', 'onnx', 'onnxruntime') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "[]"


def test_onnx_export_matches_jax(tmp_path):
    pytest.importorskip("jax2onnx", reason='the ONNX export test needs the export extra: pip install -e ".[export]"')
    pytest.importorskip("onnxruntime", reason='the ONNX export test needs the export extra: pip install -e ".[export]"')
    from pomp_jax.export import check_onnx, export_kinematic_onnx
    from pomp_jax.kinematic.config import KinematicConfig
    from pomp_jax.kinematic.model import kinematic_init
    from pomp_jax.motion.layout import MotionLayout

    lay = MotionLayout(num_joints=5, num_colliders=3, phase_channels=2, trajectory_samples=3, n_gait=2)
    cfg = KinematicConfig.from_layout(lay, "small", n_experts=3, gate_hidden=(8,), expert_hidden=16, d_w=16,
                                      den_hidden=16, time_dim=8, n_diffusion=50)
    params = kinematic_init(jax.random.PRNGKey(0), cfg)
    path = export_kinematic_onnx(params, cfg, tmp_path / "k.onnx", batch=2)
    # onnxruntime on (x, gate_in, the normals of a key) vs kinematic_apply(..., key) on the same key
    res = check_onnx(path, params, cfg, batch=2, repeats=3)
    assert res["max_abs_diff"] <= 1e-4 and res["max_abs_y"] > 1e-3, res
    assert res["onnx_ms"] > 0 and res["jax_ms"] > 0

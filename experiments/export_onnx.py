"""Export the kinematic module to ONNX (jax2onnx), check it against JAX with onnxruntime, time both.

    .venv/bin/pip install -e ".[export]"
    .venv/bin/python experiments/export_onnx.py --config small --out runs/onnx/pomp-small.onnx
    .venv/bin/python experiments/export_onnx.py --model MODEL_FOLDER_OR_CHECKPOINT --out runs/onnx/model.onnx

Without ``--model`` the weights are random (``--config`` sizes) on the shipped sample's layout (19 joints,
15 colliders, 5 phase channels, 13 trajectory samples, 3 gait labels). The graph is ``export.sampler_fn``
(encoder + the unrolled DDIM steps, noise as inputs; see pomp_jax/export.py for why). ``--try-key`` also
tries to export ``kinematic_apply`` itself with its PRNG key as an input and reports what jax2onnx says.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pomp_jax.export import check_onnx, export_kinematic_onnx  # noqa: E402


def load(args):
    if args.model is not None:
        from pomp_jax.kinematic.io import load_model

        path = Path(args.model)
        if path.is_dir():
            from pomp_jax.bundle import load_bundle
            path = load_bundle(path).kinematic
        params, cfg, _ = load_model(path)
        return params, cfg, str(path)
    from pomp_jax.kinematic.config import KinematicConfig
    from pomp_jax.kinematic.model import kinematic_init
    from pomp_jax.motion.layout import MotionLayout

    lay = MotionLayout(num_joints=19, num_colliders=15, phase_channels=5, trajectory_samples=13, n_gait=3)
    cfg = KinematicConfig.from_layout(lay, args.config)
    return jax.jit(kinematic_init, static_argnums=1)(jax.random.PRNGKey(0), cfg), cfg, f"random {args.config}"


def try_key_export(params, cfg) -> str:
    from jax2onnx import to_onnx

    from pomp_jax.kinematic.model import kinematic_apply

    def fn(x, g, key_data):
        return kinematic_apply(params, cfg, x, g, key=jax.random.wrap_key_data(key_data, impl="threefry2x32"))

    try:
        to_onnx(fn, [jax.ShapeDtypeStruct((1, cfg.d_x), jnp.float32), jax.ShapeDtypeStruct((1, cfg.d_gate), jnp.float32),
                     jax.ShapeDtypeStruct((2,), jnp.uint32)])
    except Exception as e:                                  # report, do not fail: this is the question asked
        return f"failed: {type(e).__name__}: {str(e).splitlines()[0][:300]}"
    return "ok"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None, help="model folder (pomp_jax.bundle) or `pomp train` checkpoint")
    p.add_argument("--config", choices=("small", "paper"), default="small", help="random weights of these sizes")
    p.add_argument("--out", type=Path, default=Path("runs/onnx/pomp-kinematic.onnx"))
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads (0: its default)")
    p.add_argument("--try-key", action="store_true", help="also try exporting kinematic_apply with its PRNG key")
    args = p.parse_args(argv)
    params, cfg, what = load(args)
    t0 = time.perf_counter()
    export_kinematic_onnx(params, cfg, args.out, batch=args.batch)
    res = {"model": what, "export_s": time.perf_counter() - t0, "file": str(args.out)}
    res.update(check_onnx(args.out, params, cfg, batch=args.batch, repeats=args.repeats, threads=args.threads))
    res["matches_1e-4"] = res["max_abs_diff"] <= 1e-4
    if args.try_key:
        res["export_with_prng_key"] = try_key_export(params, cfg)
    print(json.dumps(res, indent=1))
    args.out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    return 0 if res["matches_1e-4"] else 1


if __name__ == "__main__":
    sys.exit(main())

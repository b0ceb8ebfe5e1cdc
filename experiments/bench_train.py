"""Training throughput of the kinematic module against the hardware: samples/s of the step ``pomp train`` runs
(``training.make_train_step``: loss of paper eq. 5, its gradient, AdamWR with the Gamma table frozen), XLA's flop
count of that step and the fraction of a 1024^3 float32 matmul's speed it reaches, in one process.

    .venv/bin/python experiments/bench_train.py --preset small --json runs/bench_train_small.json
    .venv/bin/python experiments/bench_train.py --preset paper --batch 256 --json runs/bench_train_paper.json

Sizes of a ``MotionLayout`` (default: the Bandai-Namco 22-joint skeleton, 10 contents, 7 styles, C = 5,
S = 13), random normalised data. The JSON holds ``samples_per_s``, ``flops_per_sample`` (XLA's cost analysis of
the compiled step as the model code writes it: the reference formulation, no padding, no recomputation; the
5-step training chain is straight-line code, so every step is counted; ``flops_per_sample_scan_count`` is the
count of the same step with the chain in a ``lax.scan``, whose body the cost analysis counts once),
``achieved_gflops``, ``matmul_gflops`` (the faster of a matmul timed before and one after the steps: on a
shared machine the slower one says more about the neighbours than the hardware), ``roofline_fraction`` =
achieved / matmul, the load average and the provenance (``common.run_record``).

With ``--curves CKPT.npz ... --plot OUT.png`` it instead plots the per-epoch train/validation loss stored in
``pomp train`` checkpoints (docs/figures/model_val_loss.png).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path
from unittest import mock

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import run_record, write_json  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pomp_jax.kinematic import diffusion  # noqa: E402
from pomp_jax.kinematic.io import init_params, n_params  # noqa: E402
from pomp_jax.kinematic.model import make_loss_fn, trainable_mask  # noqa: E402
from pomp_jax.kinematic.pfnn import pfnn_loss  # noqa: E402
from pomp_jax.kinematic.train import model_config  # noqa: E402
from pomp_jax.motion.layout import MotionLayout  # noqa: E402
from pomp_jax.optim import OptimConfig  # noqa: E402
from pomp_jax.training import make_optimizer_for, make_train_step  # noqa: E402


def _flops(compiled) -> float:
    ca = compiled.cost_analysis()
    return float((ca[0] if isinstance(ca, list) else ca)["flops"])


def matmul_gflops(n: int = 1024, repeats: int = 10) -> float:
    """GFLOP/s of a jitted n^3 float32 matmul (best of ``repeats``)."""
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    mm = jax.jit(lambda a: a @ a)
    mm(a).block_until_ready()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        mm(a).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n ** 3 / best / 1e9


def bench(model: str, preset: str, layout: MotionLayout, batch: int, steps: int, log=print) -> dict:
    """samples/s (median of ``steps`` timed steps after two warm-up steps), flop counts and compile seconds."""
    cfg = model_config(model, preset, layout)
    params = init_params(model, cfg, jax.random.PRNGKey(0))
    if model == "pfnn":
        loss, trainable = (lambda p, b, k: pfnn_loss(p, cfg, b, k)), None
    else:
        loss, trainable = make_loss_fn(cfg), trainable_mask(params)
    tx = make_optimizer_for(OptimConfig(), 100, trainable)
    opt_state = tx.init(params)
    kx, ky, kp = jax.random.split(jax.random.PRNGKey(1), 3)
    data = {"x": jax.random.normal(kx, (batch, layout.d_x)), "y": jax.random.normal(ky, (batch, layout.d_y))}
    if model == "pfnn":
        data["phase"] = jax.random.uniform(kp, (batch,), maxval=6.28)
    step = jax.jit(make_train_step(loss, tx))
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    compiled = step.lower(params, opt_state, data, key).compile()
    compile_s = time.perf_counter() - t0
    flops = _flops(compiled)
    with mock.patch.object(diffusion, "sample", partial(diffusion.sample, unroll=False)):
        scan_flops = _flops(jax.jit(make_train_step(loss, tx)).lower(params, opt_state, data, key).compile())
    log(f"[{model} {preset}] {n_params(model, params):,} params, batch {batch}: compiled in {compile_s:.1f} s; "
        f"XLA counts {flops / batch / 1e6:.1f} MFLOP a sample", flush=True)
    p, s = params, opt_state
    times = []
    for i in range(steps + 2):
        t0 = time.perf_counter()
        p, s, loss_v, _ = compiled(p, s, data, jax.random.PRNGKey(i))
        loss_v.block_until_ready()
        if i >= 2:
            times.append(time.perf_counter() - t0)
            log(f"  step {i - 1}/{steps}: {times[-1] * 1e3:.0f} ms", flush=True)
    dt = float(np.median(times))
    return {"model": model, "preset": preset, "batch": batch, "n_params": n_params(model, params),
            "compile_s": compile_s, "steps": steps, "step_s_median": dt, "step_s_min": float(min(times)),
            "samples_per_s": batch / dt, "flops_per_sample": flops / batch,
            "flops_per_sample_scan_count": scan_flops / batch, "achieved_gflops": flops / dt / 1e9}


def plot_curves(paths: list[str], out: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pomp_jax import checkpoint

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for p in paths:
        meta = checkpoint.load_meta(p)
        h = meta["history"]
        ep = [r["epoch"] for r in h]
        label = f"{meta['model']} {meta['preset']}"
        line, = ax.plot(ep, [r["val_loss"] for r in h], "o-", label=f"{label} val (sampler MSE)")
        ax.plot(ep, [r["train_loss"] for r in h], "--", color=line.get_color(), label=f"{label} train loss")
        print(f"{p}: " + "; ".join(f"epoch {r['epoch']}: train {r['train_loss']:.4f}, val {r['val_loss']:.4f}"
                                   for r in h))
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (normalised units)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--joints", type=int, default=22)
    ap.add_argument("--n-gait", type=int, default=10)
    ap.add_argument("--n-style", type=int, default=7)
    ap.add_argument("--preset", choices=("small", "paper"), default="small")
    ap.add_argument("--model", choices=("pomp", "pomp-moe", "pfnn"), default="pomp")
    ap.add_argument("--batch", type=int, default=1024, help="global batch (pomp train's default: 1024)")
    ap.add_argument("--steps", type=int, default=5, help="timed steps (median)")
    ap.add_argument("--json", default=None, help="write the result here")
    ap.add_argument("--curves", nargs="*", default=None, help="pomp train checkpoints to plot")
    ap.add_argument("--plot", default="docs/figures/model_val_loss.png")
    args = ap.parse_args(argv)
    if args.curves:
        plot_curves(args.curves, args.plot)
        return 0
    layout = MotionLayout(args.joints, n_gait=args.n_gait, n_style=args.n_style)
    load_before = os.getloadavg()
    print(f"jax {jax.__version__}, devices {jax.devices()}; layout d_x {layout.d_x}, d_y {layout.d_y}; "
          f"load average {load_before[0]:.2f}", flush=True)
    before = matmul_gflops()
    res = bench(args.model, args.preset, layout, args.batch, args.steps)
    after = matmul_gflops()
    res["matmul_gflops"], res["matmul_gflops_before_after"] = max(before, after), [before, after]
    res["roofline_fraction"] = res["achieved_gflops"] / res["matmul_gflops"]
    res["layout"] = {"d_x": layout.d_x, "d_y": layout.d_y}
    res["load_average"] = {"before": list(load_before), "after": list(os.getloadavg())}
    res["run"] = run_record(args, argv, "bench_train.py")
    print(f"[{args.model} {args.preset}] {res['samples_per_s']:,.0f} samples/s, {res['achieved_gflops']:.1f} GFLOP/s "
          f"of a {res['matmul_gflops']:.0f} GFLOP/s matmul: {100 * res['roofline_fraction']:.1f} % "
          f"(load average {res['load_average']['after'][0]:.2f})", flush=True)
    write_json(res, args.json, echo=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())

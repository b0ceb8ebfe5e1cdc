"""Training throughput (samples/s) of POMP, POMP-MoE and PFNN with the sizes of a MotionLayout (default: the
Bandai-Namco 22-joint skeleton, 10 contents, 7 styles, C = 5, S = 13), random normalised data, the same
AdamW + cosine-restart step ``pomp train`` runs. Prints parameter counts and samples/s per model.

    PYTHONPATH=. .venv/bin/python experiments/bench_train.py [--preset small] [--batch 256] [--steps 10]

With ``--curves CKPT.npz ... --plot OUT.png`` it instead plots the per-epoch train/validation loss stored in
``pomp train`` checkpoints (docs/figures/model_val_loss.png).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import time_calls, training_step  # noqa: E402
from pomp_jax.kinematic.io import init_params, n_params
from pomp_jax.kinematic.model import make_loss_fn
from pomp_jax.kinematic.pfnn import pfnn_loss
from pomp_jax.kinematic.train import model_config
from pomp_jax.motion.layout import MotionLayout
from pomp_jax.optim import OptimConfig, make_optimizer


def bench(model: str, preset: str, layout: MotionLayout, batch: int, steps: int) -> None:
    cfg = model_config(model, preset, layout)
    params = init_params(model, cfg, jax.random.PRNGKey(0))
    loss = (lambda p, b, k: pfnn_loss(p, cfg, b, k)) if model == "pfnn" else make_loss_fn(cfg)
    tx = make_optimizer(OptimConfig(), 100)
    state = tx.init(params)
    kx, ky, kp = jax.random.split(jax.random.PRNGKey(1), 3)
    data = {"x": jax.random.normal(kx, (batch, layout.d_x)), "y": jax.random.normal(ky, (batch, layout.d_y)),
            "phase": jax.random.uniform(kp, (batch,), maxval=6.28)}

    @jax.jit
    def step(p, s, key):
        (l, _), g = jax.value_and_grad(loss, has_aux=True)(p, data, key)
        u, s = tx.update(g, s, p)
        return optax.apply_updates(p, u), s, l

    first, dt = time_calls(training_step(step, params, state), steps)
    print(f"[{model} {preset}] {n_params(model, params):,} params: {batch / dt:,.0f} samples/s "
          f"(batch {batch}, {dt * 1e3:.0f} ms/step, median of {steps} steps; compile {first:.1f} s)", flush=True)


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--joints", type=int, default=22)
    ap.add_argument("--n-gait", type=int, default=10)
    ap.add_argument("--n-style", type=int, default=7)
    ap.add_argument("--preset", choices=("small", "paper"), default="small")
    ap.add_argument("--models", default="pomp,pomp-moe,pfnn")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--curves", nargs="*", default=None, help="pomp train checkpoints to plot")
    ap.add_argument("--plot", default="docs/figures/model_val_loss.png")
    args = ap.parse_args()
    if args.curves:
        plot_curves(args.curves, args.plot)
        return
    layout = MotionLayout(args.joints, n_gait=args.n_gait, n_style=args.n_style)
    print(f"jax {jax.__version__}, devices {jax.devices()}; layout d_x {layout.d_x}, d_y {layout.d_y}")
    for m in args.models.split(","):
        bench(m, args.preset, layout, args.batch, args.steps)


if __name__ == "__main__":
    main()

"""Benchmark of the kinematic module: one-frame inference latency at 1 and 5 diffusion steps (small and paper
presets) and training throughput (samples/s) of the small preset. Random inputs, sizes of the paper's CMU
layout (d_x = 544, d_y = 388, d_gate = 130) unless given.

    .venv/bin/python experiments/bench_kinematic.py [--repeats 50] [--train-batch 256] [--train-steps 20]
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
from pomp_jax.kinematic import (PAPER_D_GATE, PAPER_D_X, PAPER_D_Y, KinematicConfig, count_params, kinematic_apply,
                                kinematic_init, kinematic_loss)


def bench_latency(cfg: KinematicConfig, name: str, repeats: int) -> None:
    params = jax.jit(kinematic_init, static_argnums=1)(jax.random.PRNGKey(0), cfg)
    print(f"[{name}] parameters: {count_params(params):,} ({cfg.encoder_kind})")
    x = jax.random.normal(jax.random.PRNGKey(1), (1, cfg.d_x))
    g = x[:, :cfg.d_gate]
    for steps in (1, 5):
        f = jax.jit(lambda p, x, g, k, steps=steps: kinematic_apply(p, cfg, x, g, key=k, steps=steps))
        first, med = time_calls(lambda: f(params, x, g, jax.random.PRNGKey(2)), repeats)
        print(f"[{name}] one frame, {steps} step(s): {med * 1e3:.2f} ms median over {repeats} "
              f"(first call incl. compile {first:.1f} s)")


def bench_training(cfg: KinematicConfig, batch: int, steps: int) -> None:
    params = jax.jit(kinematic_init, static_argnums=1)(jax.random.PRNGKey(0), cfg)
    opt = optax.adamw(1e-4, weight_decay=1e-4)
    state = opt.init(params)
    x = jax.random.normal(jax.random.PRNGKey(1), (batch, cfg.d_x))
    data = {"x": x, "gate_in": x[:, :cfg.d_gate], "y": jax.random.normal(jax.random.PRNGKey(2), (batch, cfg.d_y))}

    @jax.jit
    def step(p, s, key):
        (loss, _), grads = jax.value_and_grad(kinematic_loss, has_aux=True)(p, cfg, data, key)
        up, s = opt.update(grads, s, p)
        return optax.apply_updates(p, up), s, loss

    first, dt = time_calls(training_step(step, params, state), steps)
    print(f"[small] training: {batch / dt:,.0f} samples/s (batch {batch}, median of {steps} steps, "
          f"{dt * 1e3:.1f} ms/step, train_steps={cfg.train_steps}; compile {first:.1f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d-x", type=int, default=PAPER_D_X)
    ap.add_argument("--d-y", type=int, default=PAPER_D_Y)
    ap.add_argument("--d-gate", type=int, default=PAPER_D_GATE)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--train-batch", type=int, default=256)
    ap.add_argument("--train-steps", type=int, default=20)
    ap.add_argument("--skip-paper", action="store_true")
    args = ap.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}")
    small = KinematicConfig.small(args.d_x, args.d_y, args.d_gate)
    bench_latency(small, "small", args.repeats)
    if not args.skip_paper:
        bench_latency(KinematicConfig.paper(args.d_x, args.d_y, args.d_gate), "paper", args.repeats)
    bench_training(small, args.train_batch, args.train_steps)


if __name__ == "__main__":
    main()

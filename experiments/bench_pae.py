"""Benchmark of the phase encoding module: PAE training throughput and inference latency.

    .venv/bin/python experiments/bench_pae.py [--preset paper|small] [--joints 31] [--fps 60]
        [--train-batch 64] [--train-steps 5] [--repeats 5] [--big-batch 1024]

Prints, for the chosen preset: compile times, training windows/s (AdamWR step of eq. 6 on random windows),
the latency of ``phase_variables`` (encoder + FFT + phase head: what the closed loop needs per frame) and
of the whole autoencoder ``pae_apply`` for one window and for a batch of ``--big-batch`` windows (median of
``--repeats`` runs after a warm-up), and the backend. Random inputs: speed does not depend on
the values.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.nn import count_params
from pomp_jax.optim import OptimConfig, make_optimizer
from pomp_jax.phase import PAEConfig, make_pae_loss, pae_apply, pae_init, phase_variables
from pomp_jax.training import make_train_step


def _timed(fn, *args, repeats: int) -> tuple[float, float]:
    """(first call seconds including compile, median of ``repeats`` later calls)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=("paper", "small"), default="paper")
    ap.add_argument("--joints", type=int, default=31, help="N_j (the paper uses 31)")
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--train-batch", type=int, default=64)
    ap.add_argument("--train-steps", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--big-batch", type=int, default=1024)
    args = ap.parse_args(argv)

    cfg = PAEConfig.paper(args.fps) if args.preset == "paper" else PAEConfig.small(args.fps)
    D, T = 3 * args.joints, cfg.num_frames
    params = pae_init(jax.random.PRNGKey(0), cfg, D)
    rng = np.random.default_rng(0)
    report = {"backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
              "preset": args.preset, "fps": args.fps, "T": T, "input_channels": D, "kernel": cfg.kernel,
              "latent_channels": cfg.latent_channels, "params": count_params(params)}

    # Training: one jitted AdamWR step of the stage-1 loss.
    opt = make_optimizer(OptimConfig(), steps_per_epoch=100)
    step = jax.jit(make_train_step(make_pae_loss(cfg), opt))     # the step training.fit runs
    state = opt.init(params)
    batch = {"x": jnp.asarray(rng.standard_normal((args.train_batch, T, D)), jnp.float32)}
    t0 = time.perf_counter()
    p, s, loss, _ = step(params, state, batch, None)
    jax.block_until_ready(loss)
    report["train_compile_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.train_steps):
        p, s, loss, _ = step(p, s, batch, None)
    jax.block_until_ready(loss)
    dt = time.perf_counter() - t0
    report["train_step_s"] = dt / args.train_steps
    report["train_windows_per_s"] = args.train_batch * args.train_steps / dt

    # Inference: encoder + phase variables (what the closed loop needs each frame) and the full autoencoder.
    infer = jax.jit(lambda p, x: phase_variables(p, cfg, x)["input"])
    one = jnp.asarray(rng.standard_normal((1, T, D)), jnp.float32)
    big = jnp.asarray(rng.standard_normal((args.big_batch, T, D)), jnp.float32)
    c1, l1 = _timed(infer, params, one, repeats=args.repeats)
    cb, lb = _timed(infer, params, big, repeats=args.repeats)
    report.update({"phase_1_compile_s": c1, "phase_1_latency_ms": 1e3 * l1,
                   f"phase_{args.big_batch}_compile_s": cb, f"phase_{args.big_batch}_latency_ms": 1e3 * lb,
                   f"phase_{args.big_batch}_windows_per_s": args.big_batch / lb})
    full = jax.jit(lambda p, x: pae_apply(p, cfg, x)["reconstruction"])
    _, f1 = _timed(full, params, one, repeats=args.repeats)
    _, fb = _timed(full, params, big, repeats=args.repeats)
    report.update({"autoencode_1_latency_ms": 1e3 * f1, f"autoencode_{args.big_batch}_latency_ms": 1e3 * fb})
    for k, v in report.items():
        print(f"{k:>28}: {v:.4g}" if isinstance(v, float) else f"{k:>28}: {v}")
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()

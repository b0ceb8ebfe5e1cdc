"""Real-time check of the closed loop: per-frame latency of one character and throughput of batches.

    .venv/bin/python experiments/bench_rollout.py --config small --characters 32 --json runs/rollout_32.json
    .venv/bin/python experiments/bench_rollout.py --config small --batches 64 512 --out runs/bench_rollout.json

``--characters N``: the C MuJoCo host loop (``realtime.HostLoop``, batched runner, ``--threads``) for N
characters, and in the same process its network alone (``HostLoop.network_step``: the loop's jitted
kinematic and feedback stages for the same batch, no physics) and its physics alone (the runner stepping the
N characters toward the target poses the loop gave it, replayed from the same start): character frames per
second of each (``loop_char_frames_per_s``, ``network_char_frames_per_s``, ``physics_char_frames_per_s``;
with ``--pipeline``, the default, the loop is ``HostLoop(pipeline=True).rollout``, one half's physics
overlapped with the other half's network, and ``loop_plain_char_frames_per_s`` is the plain loop, ``step``
frame after frame, timed in the same run),
``--frames`` timed frames after ``--warmup`` frames (``*_cpu_s``: the process's CPU seconds of each timing,
all threads), the load average and the provenance
(``common.run_record``) in ``--json``. Without it, the older measurements below.

For each config (random-weight models of the right structure, ``bundle.write_random_bundle``, on the
shipped sample's 19-joint humanoid at 60 fps, 4 physics substeps, 13 trajectory samples, 5 phase channels,
3 gait labels, PAE 2 s window):

- latency: ``jax.jit(loop.pomp_step)`` for ONE character, compiled ahead of time (compile seconds
  reported), then ``--steps`` consecutive frames each timed to ``block_until_ready``: mean / p50 / p95 ms
  and whether p95 stays under 1000 / 60 ms (keeps up with 60 fps);
- host loop (``--host-characters``, default 1 and 8): ``realtime.HostLoop``, the loop's two jitted network
  stages around C MuJoCo (what ``pomp demo`` runs), per frame for that many characters;
- throughput: ``jax.jit(loop.batch_rollout)`` over ``--frames`` frames for each batch size (compile
  seconds, then the best of ``--repeats`` timed runs): character frames per second and ms per batch frame.

Untrained weights: the motion means nothing, the costs are those of a real model of these sizes (the
simulator's cost depends a little on the contacts, so a standing / stumbling character is a fair proxy).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from pomp_jax import loop as L  # noqa: E402
from pomp_jax.bundle import load_bundle, write_random_bundle  # noqa: E402
from pomp_jax.controls import stack_controls  # noqa: E402
from pomp_jax.demo import path_controls  # noqa: E402
from pomp_jax.motion.synthetic import synthetic_skeleton  # noqa: E402
from pomp_jax.realtime import HostLoop  # noqa: E402
from pomp_jax.sim.terrain import TerrainConfig, make_terrain  # noqa: E402
from common import run_record, write_json  # noqa: E402

FPS = 60.0


def skeleton_m():
    sk = synthetic_skeleton()
    return sk.replace(offsets=np.asarray(sk.offsets) * 0.01,
                      end_sites=tuple((p, tuple(v * 0.01 for v in o)) for p, o in sk.end_sites))


def build(config: str, terrain: str, kinematic_only: bool, tmp: Path, bundle: Path | None = None):
    """The loop's models: a random-weight bundle of ``config`` in ``tmp``, or the trained model folder
    ``bundle`` (``pomp demo``'s default: ``pomp_jax/assets/default_model``) on its own character."""
    ter = None if terrain == "flat" else make_terrain(0, TerrainConfig(kind=terrain))
    if bundle is not None:
        return load_bundle(bundle).models(ter, use_dynamics=not kinematic_only)
    folder = write_random_bundle(tmp / config, skeleton_m(), fps=FPS, preset=config, n_gait=3, substeps=4,
                                 vocab={"content": ["run", "walk", "walk-turn-left"]})
    return load_bundle(folder).models(ter, use_dynamics=not kinematic_only)


def controls(models, b: int, frames: int):
    lay = models.config.layout
    gait = np.zeros((frames, lay.n_gait), np.float32)
    gait[:, 1] = 1.0
    c = path_controls(((0.0, 0.0), (0.0, 20.0)), np.full(frames, 1.3), float(models.config.fps), gait,
                      np.zeros((frames, lay.n_style), np.float32))
    return jax.tree_util.tree_map(jnp.asarray, stack_controls([c] * b))


def latency(models, steps: int) -> dict:
    state = L.init_state(models, jax.random.PRNGKey(0))
    c = jax.tree_util.tree_map(lambda a: a[0], controls(models, 1, steps))
    ct = lambda t: jax.tree_util.tree_map(lambda a: a[t], c)  # noqa: E731
    t0 = time.perf_counter()
    step = jax.jit(L.pomp_step).lower(models, state, ct(0)).compile()
    compile_s = time.perf_counter() - t0
    for t in range(5):                                             # warm-up
        state, out = step(models, state, ct(t))
    jax.block_until_ready(out)
    times = []
    for t in range(steps):
        x = ct(t)
        t0 = time.perf_counter()
        state, out = step(models, state, x)
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t0) * 1e3)
    ms = np.asarray(times)
    p95 = float(np.percentile(ms, 95))
    return {"compile_s": compile_s, "steps": steps, "mean_ms": float(ms.mean()), "p50_ms": float(np.median(ms)),
            "p95_ms": p95, "max_ms": float(ms.max()), "keeps_up_60fps": bool(p95 < 1000.0 / 60.0),
            "failed_frames": int(np.asarray(out.failed).sum())}


def host_latency(models, steps: int, b: int = 1) -> dict:
    """``realtime.HostLoop``: the jitted network stages around C MuJoCo, per frame for ``b`` characters."""
    host = HostLoop(models, b)
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    xz = jnp.stack([jnp.arange(b, dtype=jnp.float32), jnp.zeros(b)], -1)
    state = host.init(keys, xz, jnp.zeros(b))
    c = controls(models, b, steps + 5)
    ct = lambda t: jax.tree_util.tree_map(lambda a: a[:, t], c)  # noqa: E731
    compile_s = host.warmup(state, ct(0))
    for t in range(5):                                             # warm-up
        state, out = host.step(state, ct(t))
    jax.block_until_ready(out)
    times = []
    for t in range(steps):
        x = ct(t + 5)
        t0 = time.perf_counter()
        state, out = host.step(state, x)
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t0) * 1e3)
    ms = np.asarray(times)
    p95 = float(np.percentile(ms, 95))
    return {"characters": b, "compile_s": compile_s, "steps": steps, "mean_ms": float(ms.mean()),
            "p50_ms": float(np.median(ms)), "p95_ms": p95, "max_ms": float(ms.max()),
            "keeps_up_60fps": bool(p95 < 1000.0 / 60.0), "failed_frames": int(np.asarray(out.failed).sum())}


def throughput(models, b: int, frames: int, repeats: int) -> dict:
    keys = jax.random.split(jax.random.PRNGKey(1), b)
    xz = jnp.stack([jnp.arange(b, dtype=jnp.float32) * 0.0, jnp.zeros(b)], -1)
    state = L.batch_init(models, keys, xz, jnp.zeros(b))
    c = controls(models, b, frames)
    t0 = time.perf_counter()
    run = L.batch_rollout_jit.lower(models, state, c).compile()
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, out = run(models, state, c)
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t0)
    return {"batch": b, "frames": frames, "compile_s": compile_s, "seconds": best,
            "character_frames_per_s": b * frames / best, "ms_per_batch_frame": best / frames * 1e3,
            "realtime_characters_60fps": b * frames / best / FPS, "failed": int(np.asarray(out.failed).sum())}


def start_grid(b: int, spacing: float = 1.5) -> jax.Array:
    """(b, 2) start positions (x, z) on a square grid ``spacing`` m apart around the origin: every character
    well inside the fault check's ``max_height`` (100 m; a row of 256 at 1.5 m reached 384 m, so most of
    them were reset every frame and the 256-character run timed resets)."""
    k = int(np.ceil(np.sqrt(b)))
    i = np.arange(b)
    grid = np.stack([i % k, i // k], -1).astype(np.float32) - (k - 1) / 2.0
    return jnp.asarray(grid * spacing)


def three_way(models, b: int, frames: int, warmup: int, threads: int | None = 1, pipeline: bool = True,
              log=print) -> dict:
    """Character frames/s of the host loop, its network alone and its physics alone for ``b`` characters.
    ``pipeline``: the loop is ``HostLoop(pipeline=True).rollout`` (halves overlapped), and the plain loop
    (``step`` frame after frame) is timed too; else only the plain loop."""
    host = HostLoop(models, b, threads=threads, pipeline=pipeline)
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    xz = start_grid(b)
    c = controls(models, b, warmup + frames)
    ct = [jax.tree_util.tree_map(lambda a, t=t: a[:, t], c) for t in range(warmup + frames)]
    state0 = host.init(keys, xz, jnp.zeros(b))
    compile_s = host.warmup(state0, ct[0])
    res = {"characters": b, "threads": host.runner._batch.threads if host.runner._batch else 0,
           "pipeline": pipeline, "compile_s": compile_s, "frames": frames, "warmup_frames": warmup}
    rate = lambda dt: f"{b * frames / dt:,.0f} character frames/s ({dt / frames * 1e3:.1f} ms a frame)"  # noqa: E731

    def timed(step, state):
        for t in range(warmup):
            state, out = step(state, ct[t])
        jax.block_until_ready(out)
        t0, c0 = time.perf_counter(), time.process_time()
        for t in range(warmup, warmup + frames):
            state, out = step(state, ct[t])
            jax.device_get(out)                     # the loop needs each frame's outputs on the host
        cpu[0] = time.process_time() - c0
        return time.perf_counter() - t0, out

    cpu = [0.0]                                     # process CPU seconds of the last timing (every thread)
    dt, _ = timed(host.network_step, state0)
    res["network_s"], res["network_char_frames_per_s"], res["network_cpu_s"] = dt, b * frames / dt, cpu[0]
    log(f"  network only: {rate(dt)}", flush=True)
    host.targets = []                                   # every frame's targets, for the physics replay
    if pipeline:
        state = host.init(keys, xz, jnp.zeros(b))
        state, _ = host.rollout(state, jax.tree_util.tree_map(lambda a: a[:, :warmup], c))
        t0, c0 = time.perf_counter(), time.process_time()
        state, outs = host.rollout(state, jax.tree_util.tree_map(lambda a: a[:, warmup:], c))
        dt = time.perf_counter() - t0
        res["loop_s"], res["loop_char_frames_per_s"] = dt, b * frames / dt
        res["loop_cpu_s"] = time.process_time() - c0
        res["failed_frames"] = int(np.asarray(outs.failed)[:, -1].sum())   # as the plain loop: the last frame's
        log(f"  full loop, pipelined halves: {rate(dt)}", flush=True)
        targets, host.targets = host.targets, None
    state = host.init(keys, xz, jnp.zeros(b))
    dt, out = timed(host.step, state)
    key = "loop_plain" if pipeline else "loop"
    res[f"{key}_s"], res[f"{key}_char_frames_per_s"], res[f"{key}_cpu_s"] = dt, b * frames / dt, cpu[0]
    res.setdefault("failed_frames", int(np.asarray(out.failed).sum()))
    log(f"  full loop{', plain' if pipeline else ''}:    {rate(dt)}", flush=True)
    if not pipeline:
        targets = host.targets
    host.init(keys, xz, jnp.zeros(b))                   # the same start; the loop's targets replayed
    runner, cs = host.runner, host.cstate
    for t in range(warmup):
        cs, _ = runner.step(cs, targets[t])
    t0, c0 = time.perf_counter(), time.process_time()
    for t in range(warmup, warmup + frames):
        cs, _ = runner.step(cs, targets[t])
    dt = time.perf_counter() - t0
    res["physics_s"], res["physics_char_frames_per_s"], res["physics_cpu_s"] = (dt, b * frames / dt,
                                                                                time.process_time() - c0)
    log(f"  physics only: {rate(dt)}", flush=True)
    res["loop_over_network"] = res["loop_char_frames_per_s"] / res["network_char_frames_per_s"]
    if pipeline:
        res["loop_plain_over_network"] = res["loop_plain_char_frames_per_s"] / res["network_char_frames_per_s"]
    host.close()
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", choices=("small", "paper", "both"), default="small")
    p.add_argument("--batches", type=int, nargs="*", default=[64, 512])
    p.add_argument("--frames", type=int, default=10, help="frames per throughput rollout")
    p.add_argument("--steps", type=int, default=200, help="timed single-character frames")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--terrain", default="flat", help="flat or a sim.terrain kind (bumps, stairs, ...)")
    p.add_argument("--kinematic-only", action="store_true", help="ablation: no simulator")
    p.add_argument("--host-characters", type=int, nargs="*", default=[1, 8],
                   help="character counts timed with the C MuJoCo host loop (pomp_jax.realtime)")
    p.add_argument("--no-mjx", action="store_true", help="skip the all-MJX measurements (minutes of compile)")
    p.add_argument("--out", type=Path, default=None, help="JSON of the results")
    p.add_argument("--characters", type=int, default=None,
                   help="host loop vs network alone vs physics alone for this many characters (--json)")
    p.add_argument("--warmup", type=int, default=10, help="untimed frames before the --characters timing")
    p.add_argument("--threads", type=int, default=1, help="C runner threads for --characters (HostLoop threads)")
    p.add_argument("--json", type=Path, default=None, help="JSON of the --characters measurement")
    p.add_argument("--bundle", type=Path, default=None,
                   help="--characters: a trained model folder (e.g. pomp_jax/assets/default_model, the shipped "
                        "model on its Bandai character) instead of random weights of --config")
    p.add_argument("--pipeline", action=argparse.BooleanOptionalAction, default=True,
                   help="--characters: the loop as HostLoop(pipeline=True).rollout, the plain loop timed too")
    args = p.parse_args(argv)
    if args.characters is not None:
        if args.config == "both":
            p.error("--characters takes one --config")
        load = os.getloadavg()
        print(f"[{args.config}] {args.characters} characters, {args.frames} frames; load average {load[0]:.2f}",
              flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            models = build(args.config, args.terrain, False, Path(tmp), args.bundle)
            res = {"config": args.config, "bundle": None if args.bundle is None else str(args.bundle),
                   "terrain": args.terrain, "fps": float(models.config.fps),
                   **three_way(models, args.characters, args.frames, args.warmup, args.threads, args.pipeline)}
        res["load_average"] = {"before": list(load), "after": list(os.getloadavg())}
        res["run"] = run_record(args, argv, "bench_rollout.py")
        plain = (f", plain loop / network = {100 * res['loop_plain_over_network']:.0f} %"
                 if args.pipeline else "")
        print(f"[{args.config}] loop / network = {100 * res['loop_over_network']:.0f} %{plain} "
              f"(load average {res['load_average']['after'][0]:.2f})", flush=True)
        write_json(res, args.json, echo=False)
        return 0
    configs = ["small", "paper"] if args.config == "both" else [args.config]
    res = {"device": str(jax.devices()[0].device_kind), "cpu_count": os.cpu_count(), "fps": FPS,
           "terrain": args.terrain, "physics": not args.kinematic_only, "configs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for cfg in configs:
            t0 = time.perf_counter()
            models = build(cfg, args.terrain, args.kinematic_only, Path(tmp))
            from pomp_jax.eval.metrics import parameter_count
            r = {"build_s": time.perf_counter() - t0, "kinematic_params": parameter_count(models.kinematic)}
            r["host"] = []
            for hb in ([] if args.kinematic_only else args.host_characters):
                h = host_latency(models, args.steps, hb)
                r["host"].append(h)
                print(f"[{cfg}] C MuJoCo host loop, {hb} character(s): compile {h['compile_s']:.1f} s; per frame "
                      f"mean {h['mean_ms']:.2f} ms, p50 {h['p50_ms']:.2f} ms, p95 {h['p95_ms']:.2f} ms -> keeps up "
                      f"with 60 fps: {h['keeps_up_60fps']}", flush=True)
            r["throughput"] = []
            if args.no_mjx:
                res["configs"][cfg] = r
                continue
            r["latency"] = lat = latency(models, args.steps)
            print(f"[{cfg}] one character: compile {lat['compile_s']:.1f} s; per frame mean {lat['mean_ms']:.2f} "
                  f"ms, p50 {lat['p50_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms -> keeps up with 60 fps: "
                  f"{lat['keeps_up_60fps']}", flush=True)
            for b in args.batches:
                t = throughput(models, b, args.frames, args.repeats)
                r["throughput"].append(t)
                print(f"[{cfg}] batch {b}: compile {t['compile_s']:.1f} s; {t['character_frames_per_s']:.0f} "
                      f"character frames/s ({t['ms_per_batch_frame']:.1f} ms per batch frame, "
                      f"{t['realtime_characters_60fps']:.1f} characters in real time at 60 fps)", flush=True)
            res["configs"][cfg] = r
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

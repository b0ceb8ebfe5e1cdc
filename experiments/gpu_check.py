"""The GPU check (``experiments/gpu_check.sh``): the numbers that say whether the all-MJX loop and the paper
model's training run at accelerator speed, in one process, under a time budget.

    experiments/gpu_check.sh runs/gpu_check.json            # on a machine with one GPU (under 5 minutes)
    experiments/gpu_check.sh /tmp/gpu_check.json --smoke    # tiny sizes, any machine (tests/test_gpu_check.py)

1. the MJX batched loop (``loop.batch_rollout`` jitted, kinematic module + PD + MJX + phase module, small
   random-weight model of ``bench_rollout.build``, flat ground) at 1,024, 4,096 and 16,384 characters:
   character frames/s and how many characters that keeps at 60 fps (goal: 4,096 or more on one H100);
2. the paper preset's training step (``bench_train.bench``): samples/s at batch 1,024, XLA's flops;
3. the paper preset's batch-1 latency: one frame of the full MJX loop for one character
   (``bench_rollout.latency``), mean / p50 / p95 ms.

Each part is skipped (and listed under ``skipped``) once the elapsed time passes ``--budget-s``; the JSON is
rewritten after every part, so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import run_record, write_json  # noqa: E402
import jax  # noqa: E402

import bench_rollout  # noqa: E402
import bench_train  # noqa: E402
from pomp_jax.motion.layout import MotionLayout  # noqa: E402

FULL = {"batches": (1024, 4096, 16384), "frames": 20, "repeats": 2, "train_preset": "paper", "train_batch": 1024,
        "train_steps": 3, "latency_config": "paper", "latency_steps": 50}
SMOKE = {"batches": (2, 4), "frames": 2, "repeats": 1, "train_preset": "small", "train_batch": 16,
         "train_steps": 1, "latency_config": "small", "latency_steps": 3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="runs/gpu_check.json")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CPU test of the script)")
    ap.add_argument("--budget-s", type=float, default=270.0, help="skip the parts that start after this")
    args = ap.parse_args(argv)
    sizes = SMOKE if args.smoke else FULL
    t_start = time.perf_counter()
    dev = jax.devices()[0]
    res = {"device": str(dev.device_kind), "platform": dev.platform, "smoke": args.smoke, "sizes": sizes,
           "mjx_loop": [], "train": None, "latency": None, "skipped": [], "load_average": list(os.getloadavg())}
    print(f"device {dev.device_kind} ({dev.platform}); budget {args.budget_s:.0f} s", flush=True)
    if dev.platform == "cpu" and not args.smoke:
        print("WARNING: no GPU: the full sizes on a CPU take far longer than the budget", flush=True)
    res["run"] = run_record(args, argv, "gpu_check.py")

    def over(part: str) -> bool:
        if time.perf_counter() - t_start > args.budget_s:
            res["skipped"].append(part)
            print(f"skipped {part}: over the {args.budget_s:.0f} s budget", flush=True)
            return True
        return False

    with tempfile.TemporaryDirectory() as tmp:
        models = bench_rollout.build("small", "flat", False, Path(tmp))
        for b in sizes["batches"]:
            if over(f"mjx_loop {b}"):
                continue
            t = bench_rollout.throughput(models, b, sizes["frames"], sizes["repeats"])
            res["mjx_loop"].append(t)
            print(f"MJX loop, {b} characters: {t['character_frames_per_s']:,.0f} character frames/s "
                  f"({t['realtime_characters_60fps']:,.0f} characters at 60 fps; compile {t['compile_s']:.1f} s)",
                  flush=True)
            write_json(res, args.json, echo=False)
        if not over("train"):
            layout = MotionLayout(22, n_gait=10, n_style=7)
            tr = bench_train.bench("pomp", sizes["train_preset"], layout, sizes["train_batch"], sizes["train_steps"],
                                   log=lambda *a, **k: None)
            res["train"] = tr
            print(f"training, {sizes['train_preset']} preset, batch {tr['batch']}: {tr['samples_per_s']:,.0f} "
                  f"samples/s, {tr['achieved_gflops']:.1f} GFLOP/s (compile {tr['compile_s']:.1f} s)", flush=True)
            write_json(res, args.json, echo=False)
        if not over("latency"):
            lm = models if sizes["latency_config"] == "small" else bench_rollout.build(
                sizes["latency_config"], "flat", False, Path(tmp))
            lat = bench_rollout.latency(lm, sizes["latency_steps"])
            res["latency"] = dict(lat, config=sizes["latency_config"])
            print(f"batch-1 latency, {sizes['latency_config']} config, full MJX loop: mean {lat['mean_ms']:.2f} ms, "
                  f"p50 {lat['p50_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms (compile {lat['compile_s']:.1f} s)",
                  flush=True)
    res["seconds"] = time.perf_counter() - t_start
    res["load_average_after"] = list(os.getloadavg())
    write_json(res, args.json, echo=False)
    print(f"wrote {args.json} ({res['seconds']:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

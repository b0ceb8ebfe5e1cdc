"""The closed loop's own spread: the same checkpoints evaluated with several sampler seeds (``pomp eval --seed``).

The loop amplifies float rounding, so a change that only reorders arithmetic moves its metrics. This script
measures how far they move with the sampler seed alone and, with ``--reference``, whether another run (e.g. the
code after a refactor) lies within that spread: for each metric, the reference seeds' range widened by
``--margin`` times its width, and whether the new run's mean falls inside it.

    .venv/bin/python experiments/loop_spread.py CHECKPOINT DATASET --pae PAE --fmd-encoder ENC --split val \\
        --characters 8 --frames 300 --seeds 0 1 2 --out experiments/results/spread/after.json \\
        [--reference experiments/results/spread/before.json] [--from-json A.json B.json ...]

``--from-json`` summarises ``pomp eval --out`` files already written instead of running them.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from common import REPO, run_record, write_json

METRICS = ("fmd", "foot_skating", "collider_penetration", "floating", "root_path_error_m", "success_rate",
           "mpjpe_mm")


def run_eval(args: argparse.Namespace, seed: int, out: Path) -> dict:
    """One ``pomp eval`` (a subprocess: the entry point sets the XLA flag) with sampler seed ``seed``."""
    cmd = [sys.executable, "-m", "pomp_jax.cli", "eval", args.checkpoint, args.dataset, "--split", args.split,
           "--characters", str(args.characters), "--frames", str(args.frames), "--seed", str(seed), "--out", str(out)]
    if args.dynamics:
        cmd.append("--dynamics")
    if args.pae:
        cmd += ["--pae", args.pae]
    if args.fmd_encoder:
        cmd += ["--fmd-encoder", args.fmd_encoder]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=REPO)
    return json.loads(out.read_text())


def summarise(runs: list[dict]) -> dict:
    """Per metric: the values by run, min, max, mean and (n > 1) sample standard deviation."""
    out = {}
    for k in METRICS:
        vals = [float(r[k]) for r in runs if r.get(k) is not None]
        if vals:
            out[k] = {"values": vals, "min": min(vals), "max": max(vals), "mean": statistics.fmean(vals),
                      "std": statistics.stdev(vals) if len(vals) > 1 else 0.0}
    return out


def compare(new: dict, reference: dict, margin: float) -> dict:
    """For each metric both have: the reference range widened by ``margin`` x its width, and whether the new
    mean lies inside."""
    out = {}
    for k, ref in reference.items():
        if k not in new:
            continue
        pad = margin * (ref["max"] - ref["min"])
        lo, hi = ref["min"] - pad, ref["max"] + pad
        out[k] = {"reference_range": [ref["min"], ref["max"]], "allowed": [lo, hi], "new_mean": new[k]["mean"],
                  "new_range": [new[k]["min"], new[k]["max"]], "within": bool(lo <= new[k]["mean"] <= hi)}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", nargs="?")
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pae", default=None)
    ap.add_argument("--fmd-encoder", default=None)
    ap.add_argument("--split", default="val")
    ap.add_argument("--characters", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--no-dynamics", dest="dynamics", action="store_false")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--from-json", nargs="+", default=None, help="summarise these pomp eval JSON files instead")
    ap.add_argument("--reference", default=None, help="a JSON this script wrote: is the new run within its spread?")
    ap.add_argument("--margin", type=float, default=0.25, help="widen the reference range by this x its width")
    ap.add_argument("--evaluated-commit", default=None,
                    help="with --from-json: the code commit the evaluations ran on (recorded; default this one)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.from_json:
        runs = [json.loads(Path(p).read_text()) for p in args.from_json]
        sources = list(args.from_json)
    else:
        if not (args.checkpoint and args.dataset):
            ap.error("give CHECKPOINT and DATASET (or --from-json)")
        folder = Path(args.out).with_suffix("") if args.out else Path("loop-spread")
        folder.mkdir(parents=True, exist_ok=True)
        runs = [run_eval(args, s, folder / f"seed{s}.json") for s in args.seeds]
        sources = [str(folder / f"seed{s}.json") for s in args.seeds]
    res = {"experiment": "loop_spread", **run_record(args, argv, "loop_spread.py"), "sources": sources,
           "split": runs[0].get("config", {}).get("split"),
           "seeds": [r.get("config", {}).get("seed") for r in runs],
           "evaluated": {k: runs[0].get(k) for k in ("checkpoint", "dataset", "clips", "frames", "model",
                                                      "fmd_encoder")},
           "evaluated_commit": args.evaluated_commit if args.from_json else None,
           "metrics": summarise(runs)}
    if args.reference:
        ref = json.loads(Path(args.reference).read_text())
        res["reference"] = args.reference
        res["reference_commit"] = ref.get("evaluated_commit") or (ref.get("code") or {}).get("commit")
        res["reference_metrics"] = ref["metrics"]
        res["margin"] = args.margin
        res["comparison"] = compare(res["metrics"], ref["metrics"], args.margin)
        res["all_within"] = all(c["within"] for c in res["comparison"].values())
    for k, m in res["metrics"].items():
        line = f"{k:22s} {m['mean']:10.4f}  [{m['min']:.4f}, {m['max']:.4f}]"
        if args.reference and k in res["comparison"]:
            c = res["comparison"][k]
            line += f"   reference [{c['reference_range'][0]:.4f}, {c['reference_range'][1]:.4f}] " \
                    f"{'within' if c['within'] else 'OUTSIDE'}"
        print(line)
    write_json(res, args.out, echo=False)
    return res


if __name__ == "__main__":
    main()

"""How sensitive one clip's replay (``pomp simulate``'s tracking) is to tiny perturbations of its targets.

The replay's targets are retargeted poses; a change that only reorders float arithmetic upstream (e.g. forward
kinematics in float64 instead of float32) moves them by ~1e-6. This script adds Gaussian noise of standard
deviation ``eps`` (metres / quaternion units) to the target qpos of one clip and replays it ``--trials`` times per
eps, reporting the mean body-position error against the mocap (the replay's own failure measure, mm) and the
resets. A clip whose error jumps between values at eps ~1e-5 has a replay that bifurcates: its MPJPE is only
reproducible within that spread.

    .venv/bin/python experiments/replay_sensitivity.py DATASET CLIP [--eps 0 1e-6 1e-5 1e-4] [--trials 3] \\
        [--json OUT]
"""

from __future__ import annotations

import argparse

import numpy as np

from common import body_error_mm, run_record, write_json

from pomp_jax.motion.dataset import PreparedDataset
from pomp_jax.sim.dataset_sim import choose_reference_clip
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("clip")
    ap.add_argument("--eps", type=float, nargs="+", default=[0.0, 1e-6, 1e-5, 1e-4])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ds = PreparedDataset(args.dataset)
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, ASSISTED_PD)     # the PD replay's sensitivity
    a = ds.clip(args.clip, ["local_rotations", "local_translations", "contacts"])
    t = rep.targets(args.clip, a["local_rotations"], a["local_translations"], a["contacts"])
    rng = np.random.default_rng(args.seed)
    rows = []
    for eps in args.eps:
        for trial in range(args.trials if eps > 0 else 1):
            tq = t.target_qpos + eps * rng.normal(size=t.target_qpos.shape)
            qpos, _, failed, _ = rep.track(t.runner, t.body_ids, tq, t.ref)
            rows.append({"eps": eps, "trial": trial, "body_error_mm": body_error_mm(t.model, qpos, t.body_ids, t.ref),
                         "resets": int(failed.sum())})
            print(f"eps {eps:g} trial {trial}: {rows[-1]['body_error_mm']:.1f} mm, {rows[-1]['resets']} resets",
                  flush=True)
    res = {"experiment": "replay_sensitivity", **run_record(args, argv, "replay_sensitivity.py"),
           "dataset": args.dataset, "clip": args.clip, "seed": args.seed, "rows": rows}
    write_json(res, args.json, echo=False)
    return res


if __name__ == "__main__":
    main()

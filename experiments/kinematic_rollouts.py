"""Kinematic-only rollouts (POMP without the dynamic module): do they stay up, and where are their feet?

The kinematic module fed its own output, with no simulator to keep it on the data: for each checkpoint, each
phase feedback (``--phases``: the model's own predicted phase, the default of ``pomp eval`` without
``--dynamics``, or the phase encoding module run on the kinematic output) and each terrain, every clip of the
split is rolled out with its own controls (``pomp eval``'s protocol, ``pomp_jax.eval.scoring.evaluate``), and the
rows give foot-joint and foot-collider penetration (issue 20's target: <= 15 % of frames on bumps, stairs and
boxes), the share of frames fallen (root below half its standing height), the clips that fell, foot skating,
jerk and the root path error.

    .venv/bin/python experiments/kinematic_rollouts.py DATASET --checkpoints LABEL=PATH [LABEL=PATH ...]
        [--phases predicted module] [--terrains flat bumps stairs boxes] [--split val] [--characters N]
        [--frames 300] [--out JSON]
    .venv/bin/python experiments/kinematic_rollouts.py --smoke
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import add_common_arguments, output_paths, run_record, smoke_setup, write_json  # noqa: E402

NAME = "kinematic_rollouts"
COLUMNS = ("phase_fed", "penetration", "collider_penetration", "fallen_share", "clips_fallen", "foot_skating", "jerk",
           "root_path_error_m")
HEADERS = {"phase_fed": "phase fed back", "penetration": "foot-joint penetration",
           "collider_penetration": "collider penetration", "fallen_share": "fallen", "clips_fallen": "clips fallen",
           "foot_skating": "foot skating (m/s)", "jerk": "jerk (m/s^3)", "root_path_error_m": "root path error (m)"}
FORMATS = {"penetration": "{:.1%}", "collider_penetration": "{:.1%}", "fallen_share": "{:.1%}",
           "foot_skating": "{:.3f}", "jerk": "{:.0f}", "root_path_error_m": "{:.2f}"}


def row(res: dict) -> dict:
    """The table's cells of one ``evaluate`` result."""
    f = res["falls"]
    return {"phase_fed": res["rollout_setting"]["phase_fed"], "penetration": res["penetration"],
            "collider_penetration": res.get("collider_penetration"), "fallen_share": f["fallen_share"],
            "clips_fallen": f"{f['clips_fallen']} / {f['clips']}", "foot_skating": res["foot_skating"],
            "jerk": res.get("jerk"), "root_path_error_m": res["root_path_error_m"]}


def main(argv: list[str] | None = None) -> dict:
    from pomp_jax.errors import PompInputError
    from pomp_jax.eval.config import EvalConfig
    from pomp_jax.eval.report import jsonable, markdown_table
    from pomp_jax.eval.scoring import evaluate
    from pomp_jax.loop import KINEMATIC_PHASES
    from pomp_jax.motion.dataset import PreparedDataset

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?", default=None, help="prepared dataset (not needed with --smoke)")
    ap.add_argument("--checkpoints", nargs="*", default=None, metavar="LABEL=PATH",
                    help="POMP / POMP-MoE checkpoints, each under its row label")
    ap.add_argument("--phases", nargs="+", default=["predicted", "module"], choices=KINEMATIC_PHASES)
    ap.add_argument("--terrains", nargs="+", default=["flat", "bumps", "stairs", "boxes"])
    ap.add_argument("--split", default="val")
    ap.add_argument("--characters", type=int, default=None, help="clips (default: all of the split)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0, help="sampler seed")
    ap.add_argument("--pae", default=None, help="aligned PAE (default DATASET/models/pae_aligned.npz)")
    add_common_arguments(ap, NAME)
    args = ap.parse_args(argv)
    record = run_record(args, argv, "kinematic_rollouts.py")
    if args.smoke:
        ds, paths, _ = smoke_setup(args, ("pomp",), encoder=False)
        given = {"smoke POMP": paths["pomp"]}
        args.characters, args.frames, args.terrains = args.characters or 2, min(args.frames, 40), args.terrains[:2]
    else:
        if not args.dataset or not args.checkpoints:
            raise PompInputError("give a prepared DATASET and --checkpoints LABEL=PATH (or --smoke)", field="dataset")
        ds = PreparedDataset(args.dataset)
        given = dict(kv.split("=", 1) for kv in args.checkpoints)
    out, _ = output_paths(args, NAME)
    rows, details = {}, {}
    for label, path in given.items():
        for phase in args.phases:
            for terrain in args.terrains:
                cfg = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, seed=args.seed,
                                 terrain=terrain, use_dynamics=False, kinematic_phase=phase,
                                 warmup_s=0.1 if args.smoke else EvalConfig.warmup_s)
                res = evaluate(path, ds, cfg, pae_path=args.pae, log=lambda *a: None)
                key = f"{label}, {phase} phase asked, {terrain}"
                rows[key] = row(res)
                details[key] = jsonable(res)
                print(f"{key}: {rows[key]}", flush=True)
    table = markdown_table(rows, columns=list(COLUMNS), headers=HEADERS, formats=FORMATS, row_header="rollout")
    print(table)
    res = {"experiment": NAME, **record, "dataset": str(ds.path), "split": args.split, "frames": args.frames,
           "characters": args.characters, "checkpoints": {k: str(v) for k, v in given.items()},
           "phases": args.phases, "terrains": args.terrains, "rows": rows, "table": table, "details": details}
    write_json(res, out, echo=False)
    print(f"wrote {out}")
    return res


if __name__ == "__main__":
    main()

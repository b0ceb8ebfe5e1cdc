"""Table 2: foot penetration on generated complex terrains: PFNN, POMP without the dynamic module (DM), POMP.

Every character follows a clip's root path and labels (``pomp_jax.eval.scoring.evaluate``) over a terrain of
``sim.terrain.make_terrain`` (``--terrains``, one seed each); penetration is the share of frames with a foot
joint more than 1 cm below its standing height over the terrain under it, also the mean depth; collider
penetration is the share of frames with one of the simulated character's foot colliders, dressed on the pose
(``sim.clearance.foot_collider_clearance``), more than 1 cm below the terrain: the same measure for the kinematic and
the simulated rows (the joint measure compares the simulated body with the mocap's foot joints). The POMP row
(``--dynamics``) runs the closed loop with C MuJoCo (``pomp_jax.realtime``) on the same terrain; without it, or with
``--smoke``, that row is left out. The kinematic models see the terrain only through x's terrain heights. The POMP
w/o DM row runs ``pomp-kin`` when given (a model trained with ``pomp train --impulses zeros``, as a kinematic-only
rollout has no impulses), else ``pomp`` with its impulse inputs masked; each row's ``rollout_setting`` says which.

    .venv/bin/python experiments/table2_penetration.py DATASET [--checkpoints pomp=P pfnn=P [pomp-kin=P]] [--dynamics]
        [--terrains bumps boxes] [--characters 16] [--frames 300] [--out JSON]
    .venv/bin/python experiments/table2_penetration.py --smoke
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (PAPER, add_common_arguments, add_real_arguments, dataset_and_checkpoints,  # noqa: E402
                    output_paths, run_record, smoke_setup, write_json)

NAME = "table2"


def figure(per_terrain: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    terrains = list(per_terrain)
    rows = sorted({r for t in per_terrain.values() for r in t})
    fig, ax = plt.subplots(figsize=(5, 2.8))
    w = 0.8 / max(len(rows), 1)
    for i, r in enumerate(rows):
        vals = [100 * per_terrain[t].get(r, {}).get("penetration", np.nan) for t in terrains]
        ax.bar(np.arange(len(terrains)) + i * w, vals, w, label=r)
    ax.set_xticks(np.arange(len(terrains)) + w * (len(rows) - 1) / 2, terrains)
    ax.set_ylabel("frames with penetration (%)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    from pomp_jax.eval.config import EvalConfig
    from pomp_jax.eval.report import jsonable
    from pomp_jax.eval.scoring import evaluate
    from pomp_jax.eval.report import markdown_table
    from pomp_jax.eval.release import release_record

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_real_arguments(ap, fmd=False)
    add_common_arguments(ap, NAME)
    ap.add_argument("--release", default=None,
                    help="the git tag this run is a release of; --split test needs clean code at a tag")
    ap.add_argument("--terrains", nargs="+", default=["bumps", "boxes"])
    ap.add_argument("--terrain-seed", type=int, default=0)
    ap.add_argument("--dynamics", action="store_true", help="add the POMP row (dynamic module, C MuJoCo host loop)")
    ap.add_argument("--models", default="pfnn,pomp", help="models of the kinematic rows (default pfnn,pomp)")
    args = ap.parse_args(argv)
    release = release_record(args.split, args.release, smoke=args.smoke)
    record = run_record(args, argv, "table2_penetration.py")      # at the start: the code that runs
    if args.smoke:
        ds, paths, _ = smoke_setup(args, ("pomp", "pfnn"), encoder=False)
        args.characters = args.characters or 3
        args.terrains = args.terrains[:1]
        args.dynamics = False
    else:
        given = dict(kv.split("=", 1) for kv in (args.checkpoints or []))
        ds, paths, _ = dataset_and_checkpoints(args, ("pomp", "pfnn") + (("pomp-kin",) if "pomp-kin" in given else ()))
    out, fig = output_paths(args, NAME)
    kin = "pomp-kin" if "pomp-kin" in paths else "pomp"      # the kinematic-only row: a model trained without impulses
    runs = [("PFNN", "pfnn", False), ("POMP w/o DM", kin, False)] + ([("POMP", "pomp", True)] if args.dynamics else [])
    runs = [r for r in runs if r[1].split("-")[0] in args.models.split(",") or r[2]]
    per_terrain, details = {}, {}
    for kind in args.terrains:
        per_terrain[kind] = {}
        for label, m, dyn in runs:
            cfg = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, seed=args.seed,
                             terrain=kind, terrain_seed=args.terrain_seed, use_dynamics=dyn)
            r = evaluate(paths[m], ds, cfg)
            per_terrain[kind][label] = {"penetration": r["penetration"],
                                        "penetration_mean_depth_m": r["penetration_mean_depth_m"],
                                        "collider_penetration": r.get("collider_penetration"),
                                        "collider_penetration_mean_depth_m": r.get("collider_penetration_mean_depth_m"),
                                        "foot_skating": r["foot_skating"], "fallen_share": r["falls"]["fallen_share"],
                                        **({"resets": r["resets"]} if dyn else {})}
            details[f"{kind}/{label}"] = jsonable(r)
            print(f"{kind} {label}: penetration {r['penetration']:.1%}", flush=True)
        per_terrain[kind]["mocap path (flat data)"] = {
            "penetration": r["mocap"]["penetration"], "collider_penetration": r["mocap"].get("collider_penetration")}
    rows = {f"{lab} ({kind})": v for kind, t in per_terrain.items() for lab, v in t.items()}
    cols = ["penetration", "penetration_mean_depth_m", "collider_penetration", "collider_penetration_mean_depth_m",
            "foot_skating", "fallen_share", "resets"]
    heads = {"penetration": "penetration", "penetration_mean_depth_m": "mean depth (m)",
             "collider_penetration": "collider penetration",
             "collider_penetration_mean_depth_m": "collider depth (m)",
             "foot_skating": "foot skating (m/s)", "fallen_share": "fallen", "resets": "sim resets"}
    table = markdown_table(rows, columns=cols, headers=heads)
    print(table)
    res = {"experiment": NAME, **record, "dataset": str(ds.path),
           "split": args.split, "release": release,
           "rollout_setting": {k: d["rollout_setting"] for k, d in details.items()},
           "model_files": {k: d["model_files"] for k, d in details.items()},
           "terrains": args.terrains, "terrain_seed": args.terrain_seed,
           "dynamics": bool(args.dynamics), "rows": rows, "per_terrain": per_terrain, "paper": PAPER["table2"],
           "details": details, "table": table, "figure": str(fig)}
    figure(per_terrain, fig)
    write_json(res, out, echo=False)
    print(f"wrote {out} and {fig}")
    return res


if __name__ == "__main__":
    main()

"""Fig. 4: root speed of the simulated and the target pose with and without the phase encoding module (PEM),
in the obstacle scenario of ``fig3_ablation.py`` (a box appears in front of the walking character at frame
40). Reports the mean absolute speed gap |v_sim - v_target| (m/s) over frames 40-110 and over all frames; with
``--seeds S ...`` every variant is run once per seed (the sampler's noise) and the JSON adds the per-seed gaps
and their mean (the figure shows the first seed).

    .venv/bin/python experiments/fig4_pem_velocity.py DATASET [--checkpoints pomp=P] [--pae P] [--frames 200]
        [--seeds 0 1 2]
    .venv/bin/python experiments/fig4_pem_velocity.py --smoke   # kinematic only: sim = target, gap 0
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from common import (add_common_arguments, add_real_arguments, dataset_and_checkpoints, output_paths,  # noqa: E402
                    run_record, smoke_setup, write_json)
from fig3_ablation import SEGMENT, add_scenario_arguments, run_variant  # noqa: E402

NAME = "fig4"


def speed_gap(run: dict, lo: int = SEGMENT, hi: int = 110) -> dict:
    """Mean |v_sim - v_target| (m/s) over frames [lo, hi) and over all frames."""
    d = np.abs(np.asarray(run["sim_speed"]) - np.asarray(run["target_speed"]))
    return {"gap_40_110": float(d[lo:hi].mean()) if len(d) > lo else None, "gap_all": float(d.mean())}


def figure(runs: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    live = [r for r in runs if "skipped" not in r]
    fig, ax = plt.subplots(max(len(live), 1), 1, figsize=(6, 2.2 * max(len(live), 1)), sharex=True, squeeze=False)
    for a, r in zip(ax[:, 0], live):
        a.plot(r["target_speed"], label="target")
        a.plot(r["sim_speed"], label="simulated")
        a.axvline(SEGMENT, color="k", ls=":", lw=1)
        a.set(title=r["variant"], ylabel="root speed (m/s)")
        a.legend(fontsize=7)
    ax[-1, 0].set_xlabel("frame")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_real_arguments(ap, fmd=False)
    add_common_arguments(ap, NAME)
    add_scenario_arguments(ap)
    ap.add_argument("--seeds", type=int, nargs="*", default=None, help="run every variant once per seed")
    args = ap.parse_args(argv)
    variants = ["POMP", "w/o PEM"]
    if args.smoke:
        ds, paths, _ = smoke_setup(args, ("pomp",), encoder=False)
        variants = ["w/o DM"]
        args.frames = min(args.frames or 80, 80)
    else:
        ds, paths, _ = dataset_and_checkpoints(args, ("pomp",))
    out, fig = output_paths(args, NAME)
    seeds = args.seeds or [args.seed]
    runs, per_seed = [], {}
    for seed in seeds:
        args.seed = seed
        per_seed[seed] = {}
        for v in variants:
            r = run_variant(paths["pomp"], ds, v, args, args.pae)
            if "skipped" not in r:
                r.update(speed_gap(r))
                per_seed[seed][v] = {"gap_40_110": r["gap_40_110"], "gap_all": r["gap_all"]}
                print(f"seed {seed} {v}: speed gap frames 40-110 {r['gap_40_110']}, all {r['gap_all']:.4f} m/s",
                      flush=True)
            if seed == seeds[0]:
                runs.append(r)
    mean = {v: {k: float(np.mean([per_seed[sd][v][k] for sd in seeds])) for k in ("gap_40_110", "gap_all")}
            for v in variants if all(v in per_seed[sd] for sd in seeds)}
    res = {"experiment": NAME, **run_record(args, argv, "fig4_pem_velocity.py"), "dataset": str(ds.path),
           "checkpoint": str(paths["pomp"]), "runs": runs, "seeds": seeds,
           "per_seed": {str(k): v for k, v in per_seed.items()}, "mean": mean, "figure": str(fig)}
    figure(runs, fig)
    write_json(res, out, echo=False)
    print(f"wrote {out} and {fig}")
    return res


if __name__ == "__main__":
    main()

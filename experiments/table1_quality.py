"""Table 1: motion quality and cost of PFNN, POMP-MoE (standard MoE encoder) and POMP (Ortho-MoE).

For each model, ``pomp_jax.eval.scoring.evaluate`` rolls out one character per clip of the split, steered by the
clip's own root path and labels, and measures FMD (1 s windows, the ``pomp fmd-encoder`` network), MANN foot
skating, runtime per frame and parameter count. With a style head in the encoder it also counts the styles
reproduced: every character is rerun with each style label in turn, the encoder's style head classifies the
generated windows, and a style counts when its most frequent prediction is itself (Bandai-Namco's seven
styles stand in for 100STYLE). Reference rows: the clips' mocap, and (when the dataset has ``pomp simulate``'s
slots) the replay of the same clips, the simulator tracking the mocap: what physics alone does to both metrics.

    .venv/bin/python experiments/table1_quality.py DATASET [--checkpoints pomp=P pomp-moe=P pfnn=P]
        [--fmd-encoder ENC] [--characters 32] [--frames 300] [--dynamics [--controller mpc]] [--out JSON]
        [--figure PNG]
    .venv/bin/python experiments/table1_quality.py --smoke
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from common import (MODEL_NAMES, PAPER, add_common_arguments, add_real_arguments, dataset_and_checkpoints,  # noqa: E402
                    output_paths, run_record, smoke_setup, write_json)

NAME = "table1"
MODELS = ("pfnn", "pomp-moe", "pomp")


def style_count(ckpt, ds, cfg, scorer, gen, log=print) -> dict:
    """Styles reproduced (see module doc): {"styles": "k/n", "reproduced", "per_style_accuracy"}."""
    from pomp_jax.eval.recognition import label_recognition

    r = label_recognition(ckpt, ds, cfg, scorer, gen, "style", log=lambda *_: None)
    log(f"  styles reproduced: {r['reproduced']} {r['labels']}")
    return {"styles": f"{len(r['labels'])}/{len(ds.vocab.get('style', []))}", "reproduced": r["labels"],
            "per_style_accuracy": r["per_label_accuracy"]}


def figure(rows: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    fig, ax = plt.subplots(1, 3, figsize=(9, 2.8))
    for a, key, label in zip(ax, ("fmd", "foot_skating", "runtime_ms"), ("FMD", "foot skating (m/s)", "ms/frame")):
        vals = [rows[n].get(key) if rows[n].get(key) is not None else np.nan for n in names]
        a.bar(names, vals, color=["tab:gray", "tab:orange", "tab:blue", "tab:green"][: len(names)])
        a.set_title(label, fontsize=9)
        a.tick_params(axis="x", labelsize=7, rotation=20)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    from pomp_jax.eval.clips import foot_rest_heights, select_eval_clips
    from pomp_jax.eval.config import EvalConfig
    from pomp_jax.eval.generators import load_generator, make_terrain_for
    from pomp_jax.eval.report import jsonable
    from pomp_jax.eval.scoring import evaluate, load_fmd_scorer
    from pomp_jax.errors import PompInputError
    from pomp_jax.eval.metrics import format_param_count
    from pomp_jax.eval.report import markdown_table
    from pomp_jax.eval.release import release_record

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_real_arguments(ap)
    add_common_arguments(ap, NAME)
    ap.add_argument("--release", default=None,
                    help="the git tag this run is a release of; --split test needs clean code at a tag")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--dynamics", action="store_true", help="POMP rows with the dynamic module (C MuJoCo)")
    ap.add_argument("--controller", choices=("pd", "mpc"), default="pd",
                    help="with --dynamics: the PD with the residual root force (default) or the sampling MPC at root "
                         "bound 0 (pomp eval --controller; one character after another, about 10 frames/s each)")
    ap.add_argument("--no-styles", action="store_true", help="skip the style count")
    ap.add_argument("--more-fmd-encoders", nargs="*", default=[], metavar="ENC",
                    help="more FMD encoders (e.g. other seeds of `pomp fmd-encoder`) scoring the same windows: "
                         "the rows add their mean and range over all encoders")
    args = ap.parse_args(argv)
    release = release_record(args.split, args.release, smoke=args.smoke)
    record = run_record(args, argv, "table1_quality.py")      # at the start: the code that runs
    models = args.models.split(",")
    if args.smoke:
        ds, paths, enc = smoke_setup(args, models)
        args.characters = args.characters or 3
    else:
        ds, paths, enc = dataset_and_checkpoints(args, models)
    out, fig = output_paths(args, NAME)
    base = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, seed=args.seed,
                      controller=args.controller)
    scorer = load_fmd_scorer(enc, ds, args.split) if enc is not None else None
    more = [load_fmd_scorer(Path(e), ds, args.split) for e in args.more_fmd_encoders] if scorer is not None else []
    for sc in more:
        if sc.joints != scorer.joints or sc.window != scorer.window or sc.stride != scorer.stride:
            raise PompInputError(f"joints / window / stride differ from {scorer.path}'s; the encoders must read "
                                 "the same windows", path=sc.path)

    def spread(windows) -> dict:
        """FMD mean, range and per-encoder values over all encoders ({} with one encoder or no windows)."""
        if not more or windows is None:
            return {}
        vals = [scorer.score(windows)] + [sc.score(windows) for sc in more]
        if any(v is None for v in vals):
            return {}
        return {"fmd_mean": float(np.mean(vals)), "fmd_range": f"{min(vals):.0f}-{max(vals):.0f}",
                "fmd_per_encoder": [float(v) for v in vals]}

    rows, results = {}, {}
    for m in models:
        cfg = replace(base, use_dynamics=args.dynamics and m != "pfnn")
        names = select_eval_clips(ds, cfg.split, cfg.characters)
        gen = load_generator(paths[m], ds, cfg, terrain=make_terrain_for(cfg), foot_rest=foot_rest_heights(ds, names))
        r = evaluate(paths[m], ds, cfg, scorer=scorer, generator=gen)
        row = {"fmd": r.get("fmd"), **spread(r.get("_windows")), "foot_skating": r["foot_skating"],
               "jerk": r.get("jerk"), "fallen_share": r["falls"]["fallen_share"], "runtime_ms": r["runtime_ms"],
               "n_params": format_param_count(r["n_params"])}
        if scorer is not None and not args.no_styles and len(ds.vocab.get("style", [])) >= 2:
            sc = style_count(paths[m], ds, cfg, scorer, gen)
            row["styles"] = sc["styles"]
            r["style_count"] = sc
        rows[MODEL_NAMES.get(m, m)] = row
        results[m] = r
        print(f"{m}: {row}", flush=True)
    first = next(iter(results.values()))     # the reference rows are the same clips for every model
    rows["mocap (same clips)"] = {"fmd": first.get("fmd_mocap"), **spread(first.get("_windows_mocap")),
                                  "foot_skating": first["mocap"]["foot_skating"], "jerk": first["mocap"].get("jerk"),
                                  "fallen_share": first["mocap"]["falls"]["fallen_share"]}
    if first.get("replay") is not None:       # the simulator tracking the same clips (pomp simulate's replay)
        rows["replayed mocap (simulator, same clips)"] = {"fmd": first.get("fmd_replay"),
                                                          **spread(first.get("_windows_replay")),
                                                          "foot_skating": first["replay"]["foot_skating"],
                                                          "jerk": first["replay"].get("jerk")}
    full = {m: jsonable(r) for m, r in results.items()}
    cols = ["fmd"] + (["fmd_mean", "fmd_range"] if more else []) + ["foot_skating", "jerk", "fallen_share",
                                                                     "runtime_ms", "n_params", "styles"]
    heads = {"fmd": "FMD", "fmd_mean": f"FMD, mean of {1 + len(more)} encoders", "fmd_range": "FMD range",
             "foot_skating": "foot skating (m/s)", "jerk": "jerk (m/s^3)", "fallen_share": "fallen",
             "runtime_ms": "runtime (ms/frame)",
             "n_params": "#params", "styles": "#styles"}
    table = markdown_table(rows, columns=cols, headers=heads)
    print(table)
    print(markdown_table(PAPER["table1"], columns=cols, headers=heads, row_header="Paper"))
    res = {"experiment": NAME, **record, "dataset": str(ds.path),
           "split": args.split, "release": release, "dynamics": bool(args.dynamics),
           "rollout_setting": {MODEL_NAMES.get(m, m): r["rollout_setting"] for m, r in results.items()},
           "model_files": {MODEL_NAMES.get(m, m): r["model_files"] for m, r in results.items()},
           "fmd_encoder": None if enc is None else str(enc),
           "more_fmd_encoders": [str(e) for e in args.more_fmd_encoders],
           "rows": rows, "paper": PAPER["table1"], "details": full, "table": table, "figure": str(fig)}
    figure({k: v for k, v in rows.items()}, fig)
    write_json(res, out, echo=False)
    print(f"wrote {out} and {fig}")
    return res


if __name__ == "__main__":
    main()

"""Styles and contents recognised in the generated motion (issue 22: every style >= 70 %, every action >= 70 %).

For each model, every evaluated character is rerun with one style forced on every frame, and the clips are run with
their own contents (path, speed and the content one-hot that ``pomp demo --action NAME`` sets); the FMD encoder's
style / content head, trained on the mocap (``pomp fmd-encoder``: 1 s windows of root-frame joint positions and
velocities), labels the generated windows (``pomp_jax.eval.recognition``). The mocap row is the encoder on the
same clips' own windows, per label: the ceiling. Per label and model: the share of windows recognised as the
label asked for. ``--characters`` spreads the clips over the split; contents no evaluated clip has are not
measured (a val split needs clips of every action).

    .venv/bin/python experiments/recognition.py DATASET --checkpoints pomp=P [pomp-moe=P pfnn=P]
        [--what style content] [--split val] [--characters 8] [--frames 300] [--dynamics] [--out JSON]
    .venv/bin/python experiments/recognition.py --smoke
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from common import (MODEL_NAMES, add_common_arguments, add_real_arguments, dataset_and_checkpoints,  # noqa: E402
                    output_paths, run_record, smoke_setup, write_json)

NAME = "recognition"
TARGET = 0.7                       # issue 22: each style and each action recognised in >= 70 % of the windows


def mocap_accuracy(ds, names: list[str], scorer, what: str) -> dict:
    """{label: share of the clips' own windows that the head labels correctly} (labels with windows)."""
    from pomp_jax.eval.fmd_encoder import dataset_windows
    from pomp_jax.eval.recognition import HEADS

    win, lab = dataset_windows(ds, None, seconds=scorer.cfg.window_seconds, stride_seconds=0.25,
                               joints=scorer.joints or None, names=names)
    pred = scorer.predict_style(win)[:, HEADS.index(what)]
    true = lab[:, HEADS.index(what)]
    vocab = list(ds.vocab.get(what, []))
    return {vocab[k]: float(np.mean(pred[true == k] == k)) for k in np.unique(true) if k >= 0}


def main(argv: list[str] | None = None) -> dict:
    from pomp_jax.eval.clips import foot_rest_heights, select_eval_clips
    from pomp_jax.eval.config import EvalConfig
    from pomp_jax.eval.generators import load_generator, make_terrain_for
    from pomp_jax.eval.recognition import HEADS, label_recognition
    from pomp_jax.eval.release import release_record
    from pomp_jax.eval.report import markdown_table
    from pomp_jax.eval.scoring import load_fmd_scorer
    from pomp_jax.errors import PompInputError

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_real_arguments(ap)
    add_common_arguments(ap, NAME)
    ap.set_defaults(split="val")
    ap.add_argument("--release", default=None, help="the git tag a test-split run is a release of")
    ap.add_argument("--models", default="pomp", help="comma-separated: pomp, pomp-moe, pfnn")
    ap.add_argument("--what", nargs="+", default=list(HEADS), choices=list(HEADS))
    ap.add_argument("--dynamics", action="store_true", help="POMP rows with the dynamic module (C MuJoCo)")
    args = ap.parse_args(argv)
    release = release_record(args.split, args.release, smoke=args.smoke)
    record = run_record(args, argv, "recognition.py")
    models = args.models.split(",")
    if args.smoke:
        ds, paths, enc = smoke_setup(args, models)
        args.characters, args.frames = args.characters or 2, args.frames or 40
    else:
        ds, paths, enc = dataset_and_checkpoints(args, models)
    if enc is None:
        raise PompInputError("no FMD encoder: train one (`pomp fmd-encoder DATASET OUT`) or pass --fmd-encoder",
                             field="fmd_encoder")
    out, _ = output_paths(args, NAME)
    base = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, seed=args.seed,
                      warmup_s=0.1 if args.smoke else EvalConfig.warmup_s)
    scorer = load_fmd_scorer(enc, ds, args.split)
    names = select_eval_clips(ds, args.split, args.characters)
    rest = foot_rest_heights(ds, names)
    per_model, tables = {}, {}
    for what in args.what:
        rows = {"mocap (same clips)": {k: f"{100 * v:.0f} %" for k, v in mocap_accuracy(ds, names, scorer,
                                                                                     what).items()}}
        for m in models:
            cfg = replace(base, use_dynamics=args.dynamics and m != "pfnn")
            gen = load_generator(paths[m], ds, cfg, terrain=make_terrain_for(cfg), foot_rest=rest)
            print(f"{m}: {what} labels, {len(names)} {args.split} clips x {args.frames} frames", flush=True)
            r = label_recognition(paths[m], ds, cfg, scorer, gen, what)
            per_model.setdefault(MODEL_NAMES.get(m, m), {})[what] = r
            rows[MODEL_NAMES.get(m, m)] = {k: f"{100 * v:.0f} %" for k, v in r["per_label_accuracy"].items()}
        tables[what] = markdown_table(rows, row_header=f"{what} asked for")
        print(tables[what])
    met = {name: {what: all(v >= TARGET for v in r[what]["per_label_accuracy"].values()) for what in r}
           for name, r in per_model.items()}
    res = {"experiment": NAME, **record, "dataset": str(ds.path), "split": args.split, "release": release,
           "clips": names, "frames": args.frames, "dynamics": bool(args.dynamics), "fmd_encoder": str(enc),
           "target": TARGET, "models": {MODEL_NAMES.get(m, m): str(paths[m]) for m in models},
           "results": per_model, "target_met": met, "tables": tables}
    write_json(res, out, echo=False)
    print(f"wrote {out}")
    return res


if __name__ == "__main__":
    main()

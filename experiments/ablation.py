"""The loop's departures from the paper, each switched off alone and all of them off (the paper's loop as
written), closed loop with C MuJoCo on a split (val by default) with one model, over several sampler seeds.

Departures measured at inference (``eval.config.EvalConfig``):

- the phase-locked filter on the phase encoding module's output (``LoopConfig.phase_smoothing`` -> 0);
- the artificial frames' residual faded out instead of held (inference window mode "fade" -> "hold");
- the normalised inputs clipped to +-2 standard deviations (``input_clip`` -> None).

Training-time rows (the self-distillation term of the kinematic loss off; the orthogonality penalty on cosines
instead of the paper's raw dot products) need a retrained model: ``--trained ROW=CHECKPOINT`` gives one (``pomp
train ... --diffusion-weight 0`` or ``--ortho-form cosine``, otherwise the defaults' recipe: its config must
differ from the defaults' checkpoint in the row's field alone, and its training record match), evaluated with the loop's defaults; without one a row is listed
as not measured. ``--kinematic`` / ``--pae`` evaluate checkpoints other than ``--model``'s folder. Per row and seed: FMD, foot skating, jerk, tracking
success, the external wrench's share of physics steps above 5 % outside pushes (and MPJPE, resets); per row
the mean and range over the seeds, beside the mocap of the same clips.

With the self-distillation row's checkpoint and the all-off row, one more row: every inference-time departure
off on that checkpoint, "everything off (the paper as written)": the paper's loop and loss.

``--impulses``: the kinematic-only rows instead (no simulator, so no contact impulses): the model without
its dynamic module, and PFNN checkpoints (``--pfnn LABEL=PATH``, e.g. one trained on the replay's impulses
and one trained without), fed masked impulses (normalised to 0, the training mean: the default) or zero
impulses, and the setting of the tables before issue 24 (zeros, PFNN's inputs unclipped). Writes
experiments/results/impulse_inputs.json.

    .venv/bin/python experiments/ablation.py DATASET [--model DIR] [--split val] [--characters 8]
        [--frames 300] [--seeds 0 1] [--rows defaults 'phase filter off' ...] [--out JSON]
    .venv/bin/python experiments/ablation.py DATASET --impulses [--pfnn replay=P zeros=P]
    .venv/bin/python experiments/ablation.py --smoke [--impulses]

The same run with checkpoints of another training seed (``--kinematic`` / ``--trained``, e.g. ``--rows defaults``)
written to ``experiments/results/seeds/ablation_training_seed<N>.json`` is a repeat: ``make_results.py`` puts it
beside the main run (the table over training seeds), since a row's margin over the defaults means little unless
it holds for another training run.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from common import RESULTS, run_record, work_dir, write_json  # noqa: E402

NAME = "ablation"
# row -> EvalConfig fields switched from the loop's defaults
ROWS = {
    "defaults": {},
    "phase filter off": {"phase_smoothing": 0.0},
    "residual held": {"window_mode": "hold"},
    "no input clip": {"input_clip": None},
    "all off (the paper's loop)": {"phase_smoothing": 0.0, "window_mode": "hold", "input_clip": None},
}
NOT_MEASURED = {
    "self-distillation term off": "training: the kinematic loss's denoising term on the model's own codes "
                                  "(KinematicConfig.diffusion_weight) needs a retrained model",
    "cos^2 penalty for raw <w_i, w_j>": "training: the Ortho-MoE penalty on normalised cosines instead of the "
                                        "paper's raw dot products (kinematic.moe.ortho_penalty) needs a retrained "
                                        "model",
}
# training-time rows -> KinematicConfig fields of the retrained checkpoint (--trained ROW=CHECKPOINT); the
# defaults follow the paper's raw penalty, so its cos^2 form is a row switched on
TRAINED = {
    "self-distillation term off": {"diffusion_weight": 0.0},
    "cos^2 penalty for raw <w_i, w_j>": {"ortho_form": "cosine"},
}
# the paper as written: every inference-time departure off, on the checkpoint trained without the
# self-distillation term (run when --trained gives that row's checkpoint)
PAPER_AS_WRITTEN = "everything off (the paper as written)"
PAPER_FROM = "self-distillation term off"
ALL_OFF = "all off (the paper's loop)"
METRICS = ("fmd", "foot_skating", "jerk", "success_rate", "ext_share_above", "mpjpe_mm", "resets")


def run_metrics(r: dict) -> dict:
    """The table's numbers of one ``evaluate`` result."""
    ew = (r.get("external_wrench") or {}).get("outside_push") or {}
    return {"fmd": r.get("fmd"), "foot_skating": r["foot_skating"], "jerk": r.get("jerk"),
            "success_rate": r.get("success_rate"), "ext_share_above": ew.get("share_above"),
            "mpjpe_mm": r.get("mpjpe_mm"), "resets": r.get("resets")}


def over_seeds(per_seed: dict, metrics=METRICS) -> tuple[dict, dict]:
    """(mean, [min, max]) of each metric over the seeds (None where a seed has none)."""
    mean, rng = {}, {}
    for k in metrics:
        vals = [m[k] for m in per_seed.values()]
        if any(v is None for v in vals):
            mean[k], rng[k] = None, None
            continue
        mean[k], rng[k] = float(np.mean(vals)), [float(min(vals)), float(max(vals))]
    return mean, rng


def merge_runs(old: dict, new: dict) -> dict:
    """``new`` with the seeds of ``old`` (an ablation JSON of the same model files, dataset, split, clips, frames,
    rows and rollout settings; their seeds disjoint) folded in; the runs' records kept under ``runs``."""
    from pomp_jax.errors import PompInputError

    for k in ("dataset", "split", "clips", "frames", "model_files", "rollout_setting"):
        if old.get(k) != new.get(k):
            raise PompInputError(f"--add-to: {k} differs from the earlier run's", field="add_to")
    if set(old["seeds"]) & set(new["seeds"]) or set(old["rows"]) != set(new["rows"]):
        raise PompInputError("--add-to: the seeds must be new and the rows the same", field="add_to")
    rows = {}
    for name, row in new["rows"].items():
        per_seed = {**old["rows"][name]["per_seed"], **row["per_seed"]}
        mean, rng = over_seeds(per_seed)
        rows[name] = dict(row, per_seed=per_seed, mean=mean, range=rng,
                          external_wrench={**old["rows"][name]["external_wrench"], **row["external_wrench"]})
    record = ("command", "smoke", "hardware", "date", "code", "release")
    runs = old.get("runs") or [{k: old.get(k) for k in record} | {"seeds": old["seeds"]}]
    return dict(new, rows=rows, seeds=sorted(old["seeds"] + new["seeds"]),
                runs=runs + [{k: new.get(k) for k in record} | {"seeds": new["seeds"]}])


# kinematic-only rows of --impulses: (label, EvalConfig fields); the tables before issue 24 fed zero impulses,
# and PFNN's inputs unclipped (the loop's were clipped)
IMPULSE_SETTINGS = (("masked", {"kinematic_impulses": "mask"}), ("zeros", {"kinematic_impulses": "zeros"}),
                    ("zeros, inputs unclipped", {"kinematic_impulses": "zeros", "input_clip": None}))
KINEMATIC_METRICS = ("fmd", "foot_skating", "jerk")


def impulse_rows(ds, models: dict, pae, base, scorer, rest, seeds, log=print) -> tuple[dict, dict, dict]:
    """The --impulses rows: every checkpoint of ``models`` ({label: path}, kinematic only; ``pae`` the phase
    module of the POMP ones) under each of ``IMPULSE_SETTINGS`` (PFNN's unclipped row only for PFNN: the
    setting its table rows had; a checkpoint trained on zero impulses has them masked whatever is asked).
    Returns (rows, rollout settings, model files)."""
    from pomp_jax.eval.generators import load_generator, make_terrain_for, rollout_setting
    from pomp_jax.eval.scoring import evaluate, model_files

    rows, settings, files = {}, {}, {}
    for label, ckpt in models.items():
        seen = set()
        for what, fields in IMPULSE_SETTINGS:
            cfg = replace(base, use_dynamics=False, **fields)
            gen = load_generator(ckpt, ds, cfg, pae_path=pae, terrain=make_terrain_for(cfg), foot_rest=rest)
            key = (gen.impulses_fed, gen.models.config.input_clip)
            if key in seen or (gen.kind != "pfnn" and gen.models.config.input_clip is None):
                continue
            seen.add(key)
            trained = gen.meta["pairs"].get("impulses")
            row = (f"{label}, impulses {what}" if trained != "zeros" else
                   f"{label}, impulses masked (trained as zeros)" + (", inputs unclipped" if key[1] is None else ""))
            per_seed = {}
            for seed in (seeds if gen.kind != "pfnn" else seeds[:1]):       # PFNN draws nothing: one seed
                r = evaluate(ckpt, ds, replace(cfg, seed=seed), scorer=scorer, generator=gen, log=lambda *_: None)
                per_seed[str(seed)] = {k: r.get(k) for k in KINEMATIC_METRICS}
                log(f"[ablation --impulses] {row:60s} seed {seed}: " + ", ".join(
                    f"{k} {v:.4g}" for k, v in per_seed[str(seed)].items() if v is not None))
            mean, rng = over_seeds(per_seed, KINEMATIC_METRICS)
            pairs, tc = gen.meta.get("pairs") or {}, gen.meta.get("train_config") or {}
            rows[row] = {"checkpoint": label, "mean": mean, "range": rng, "per_seed": per_seed,
                         "impulses_trained": trained,
                         "training": {"dataset": gen.meta.get("dataset"), "clips": pairs.get("clips"),
                                      "pairs": pairs.get("pairs"), "epochs": tc.get("epochs"),
                                      "seed": tc.get("seed"), "n_params": gen.n_params}}
            settings[row] = {k: v for k, v in rollout_setting(gen, cfg).items() if k != "sampler_seed"}
            files[label] = model_files(gen, scorer.path)
    return rows, settings, files


def training_seed(path: Path) -> int | None:
    """The training seed recorded in a ``pomp train`` checkpoint (None for untrained smoke checkpoints)."""
    from pomp_jax import checkpoint

    return (checkpoint.load_meta(path).get("train_config") or {}).get("seed")


def trained_rows(specs: list[str], defaults_checkpoint: Path) -> dict[str, Path]:
    """{row: checkpoint} of ``--trained ROW=CHECKPOINT``, each checked against the defaults' checkpoint: its model
    config differs in the row's fields alone (set to the row's values) and its training record (epochs, batch, lr,
    seed, pairs) is the same, so the row measures the one switch."""
    from pomp_jax import checkpoint
    from pomp_jax.errors import PompInputError
    from pomp_jax.kinematic.io import LEGACY_ORTHO_FORM

    out = {}
    ref = checkpoint.load_meta(defaults_checkpoint) if specs else None
    for spec in specs:
        row, sep, path = spec.partition("=")
        if not sep or row not in TRAINED:
            raise PompInputError(f"--trained {spec!r}: expected ROW=CHECKPOINT with ROW one of {list(TRAINED)}",
                                 field="trained")
        meta = checkpoint.load_meta(path)
        defaults_cfg = {"ortho_form": LEGACY_ORTHO_FORM, **ref["model_config"]}
        want = {**defaults_cfg, **TRAINED[row]}
        got = {"ortho_form": LEGACY_ORTHO_FORM, **meta["model_config"]}
        diff = {k: (want[k], got.get(k)) for k in want if got.get(k) != want[k]}
        if diff or meta.get("model") != ref.get("model"):
            raise PompInputError(f"--trained {row!r}: {path}'s model ({meta.get('model')}) config differs from the "
                                 f"defaults' checkpoint ({ref.get('model')}) plus {TRAINED[row]} in {diff} "
                                 "(wanted, found)", path=path, field="model_config")
        recipe = lambda m: ({k: v for k, v in (m.get("train_config") or {}).items() if k != "progress"},  # noqa: E731
                            m["pairs"], m.get("dataset"))
        if recipe(meta) != recipe(ref):
            raise PompInputError(f"--trained {row!r}: {path} was not trained with the defaults' checkpoint's recipe "
                                 f"(train config, pairs, dataset): {recipe(meta)} against {recipe(ref)}",
                                 path=path, field="train_config")
        out[row] = Path(path)
    return out


def row_specs(loop_rows: list[str], trained: dict[str, Path], kin: Path) -> dict[str, tuple[Path, dict, dict]]:
    """{row: (checkpoint, EvalConfig fields, what the row switches)}: the loop rows on the defaults' checkpoint,
    the training-time rows on theirs with the loop's defaults, and the paper as written (``PAPER_AS_WRITTEN``)
    when both its parts are there."""
    specs = {r: (kin, ROWS[r], dict(ROWS[r])) for r in loop_rows}
    specs.update({r: (path, {}, dict(TRAINED[r])) for r, path in trained.items()})
    if PAPER_FROM in trained and ALL_OFF in loop_rows:
        specs[PAPER_AS_WRITTEN] = (trained[PAPER_FROM], ROWS[ALL_OFF], {**TRAINED[PAPER_FROM], **ROWS[ALL_OFF]})
    return specs


def main(argv: list[str] | None = None) -> dict:
    from pomp_jax.demo import DEFAULT_MODEL
    from pomp_jax.eval.clips import foot_rest_heights, select_eval_clips
    from pomp_jax.eval.config import EvalConfig
    from pomp_jax.eval.generators import load_generator, make_terrain_for, rollout_setting
    from pomp_jax.eval.release import release_record
    from pomp_jax.eval.scoring import evaluate, load_fmd_scorer, model_files
    from pomp_jax.errors import PompInputError
    from pomp_jax.motion.prepared import PreparedDataset

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?", default=None, help="prepared dataset (not needed with --smoke)")
    ap.add_argument("--model", default=str(DEFAULT_MODEL), help="model folder (kinematic.npz, pae_aligned.npz)")
    ap.add_argument("--fmd-encoder", default=None, help="default DATASET/models/fmd_encoder.npz")
    ap.add_argument("--split", default="val")
    ap.add_argument("--release", default=None, help="the git tag a test-split run is a release of")
    ap.add_argument("--characters", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), help=f"rows of {list(ROWS)}")
    ap.add_argument("--kinematic", default=None, help="kinematic checkpoint (default --model's kinematic.npz)")
    ap.add_argument("--pae", default=None, help="aligned-PAE checkpoint (default --model's pae_aligned.npz)")
    ap.add_argument("--trained", nargs="*", default=[], metavar="ROW=CHECKPOINT",
                    help=f"retrained checkpoints of the training-time rows {list(TRAINED)}")
    ap.add_argument("--add-to", default=None, metavar="JSON",
                    help="an earlier ablation JSON of the same model, dataset, split, clips and frames: its seeds are "
                         "kept and --seeds (new ones) added, means and ranges recomputed over all of them")
    ap.add_argument("--impulses", action="store_true", help="the kinematic-only rows' impulse inputs (module doc)")
    ap.add_argument("--pfnn", nargs="*", default=[], metavar="LABEL=PATH", help="PFNN checkpoints for --impulses")
    ap.add_argument("--note", default=None, help="how the --pfnn checkpoints were made (recorded as is)")
    ap.add_argument("--smoke", action="store_true", help="tiny synthetic dataset and untrained model (tests)")
    ap.add_argument("--work", default=None, help="folder for the smoke dataset and models")
    ap.add_argument("--out", default=None, help=f"JSON (default experiments/results/{NAME}.json; smoke: in --work)")
    args = ap.parse_args(argv)
    unknown = [r for r in args.rows if r not in ROWS]
    if unknown or len(args.seeds) < 1:
        raise PompInputError(f"rows {unknown}: expected some of {list(ROWS)}", field="rows")
    release = release_record(args.split, args.release, smoke=args.smoke)
    record = run_record(args, argv, "ablation.py")      # at the start: the code that runs
    if args.smoke:
        from pomp_jax.eval.smoke import smoke_dataset, smoke_encoder, smoke_models, smoke_pae

        work = Path(work_dir(args))
        ds = smoke_dataset(work)
        made = smoke_models(ds, work / "models", ("pomp", "pfnn") if args.impulses else ("pomp",))
        kin = made["pomp"]
        if not args.impulses and not args.trained:     # the training-time row's plumbing: a second untrained model
            from pomp_jax.eval.smoke import TINY, untrained_checkpoint

            row = "self-distillation term off"
            path = untrained_checkpoint(ds, "pomp", work / "models" / "pomp-smoke-nodistill.npz", seed=1,
                                        model_changes=TINY + tuple(TRAINED[row].items()))
            args.trained = [f"{row}={path}"]
        args.pfnn = [f"smoke PFNN={made['pfnn']}"] if args.impulses else []
        pae = smoke_pae(ds, work / "models" / "pae_aligned.npz", kin)
        enc = smoke_encoder(ds, work / "models" / "fmd_encoder.npz")
        args.characters, args.frames = 2, 40
    else:
        if not args.dataset:
            raise PompInputError("give a prepared DATASET (or --smoke)", field="dataset")
        ds = PreparedDataset(args.dataset)
        kin = Path(args.kinematic) if args.kinematic else Path(args.model) / "kinematic.npz"
        pae = Path(args.pae) if args.pae else Path(args.model) / "pae_aligned.npz"
        enc = Path(args.fmd_encoder) if args.fmd_encoder else ds.path / "models" / "fmd_encoder.npz"
        if not enc.exists():
            raise PompInputError("no FMD encoder (pomp fmd-encoder DATASET ENC or --fmd-encoder)", path=enc)
    name = "impulse_inputs" if args.impulses else NAME
    out = Path(args.out) if args.out else (Path(work_dir(args)) / f"{name}.json" if args.smoke
                                           else RESULTS / f"{name}.json")
    base = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, use_dynamics=True,
                      physics="mujoco", warmup_s=0.1 if args.smoke else EvalConfig.warmup_s)
    scorer = load_fmd_scorer(enc, ds, args.split)
    names = select_eval_clips(ds, args.split, args.characters)
    rest = foot_rest_heights(ds, names)
    if args.impulses:
        models = {"POMP w/o DM": kin, **{k: Path(v) for k, v in (kv.split("=", 1) for kv in args.pfnn)}}
        rows, settings, files = impulse_rows(ds, models, pae, base, scorer, rest, args.seeds)
        res = {"experiment": name, **record, "dataset": str(ds.path),
               "split": args.split, "release": release, "clips": names, "frames": args.frames,
               "seeds": list(args.seeds), "fmd_encoder": str(enc), "model_files": files, "rows": rows,
               "rollout_setting": settings, "metrics": list(KINEMATIC_METRICS), "note": args.note}
        write_json(res, out, echo=False)
        print(f"[ablation --impulses] wrote {out}")
        return res
    trained = trained_rows(args.trained, kin)
    rows, settings, mocap, files = {}, {}, None, None
    for row, (ckpt, loop_fields, switched) in row_specs(args.rows, trained, kin).items():
        cfg = replace(base, **loop_fields)
        gen = load_generator(ckpt, ds, cfg, pae_path=pae, terrain=make_terrain_for(cfg), foot_rest=rest)
        per_seed, wrench = {}, {}
        for seed in args.seeds:
            r = evaluate(kin, ds, replace(cfg, seed=seed), scorer=scorer, generator=gen, log=lambda *_: None)
            per_seed[str(seed)] = run_metrics(r)
            wrench[str(seed)] = r.get("external_wrench")
            print(f"[ablation] {row:28s} seed {seed}: " + ", ".join(
                f"{k} {v:.4g}" for k, v in per_seed[str(seed)].items() if v is not None), flush=True)
            if mocap is None:
                mocap = {"fmd": r.get("fmd_mocap"), "foot_skating": r["mocap"]["foot_skating"],
                         "jerk": r["mocap"].get("jerk")}
                files = model_files(gen, scorer.path)
        mean, rng = over_seeds(per_seed)
        settings[row] = {k: v for k, v in rollout_setting(gen, cfg).items() if k != "sampler_seed"}
        rows[row] = {"switched": switched, "mean": mean, "range": rng, "per_seed": per_seed, "external_wrench": wrench}
        rows[row]["training_seed"] = training_seed(ckpt)
        if ckpt != kin:
            rows[row].update(retrained=True, model_files=model_files(gen, scorer.path))
    res = {"experiment": NAME, **record, "dataset": str(ds.path),
           "split": args.split, "release": release, "clips": names, "frames": args.frames,
           "seeds": list(args.seeds), "fmd_encoder": str(enc), "model_files": files, "rows": rows,
           "not_measured": {k: v for k, v in NOT_MEASURED.items() if k not in trained}, "mocap": mocap,
           "rollout_setting": settings, "metrics": list(METRICS)}
    if args.add_to:
        res = merge_runs(json.loads(Path(args.add_to).read_text()), res)
    write_json(res, out, echo=False)
    print(f"[ablation] wrote {out}")
    return res


if __name__ == "__main__":
    main()

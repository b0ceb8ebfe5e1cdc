"""The loop's departures from the paper, each switched off alone and all of them off (the paper's loop as
written), closed loop with C MuJoCo on a split (val by default) with one model, over several sampler seeds.

Departures measured at inference (``eval.config.EvalConfig``):

- the phase-locked filter on the phase encoding module's output (``LoopConfig.phase_smoothing`` -> 0);
- the artificial frames' residual faded out instead of held (inference window mode "fade" -> "hold");
- the normalised inputs clipped to +-2 standard deviations (``input_clip`` -> None).

Departures of the training (the self-distillation term of the kinematic loss, the cos^2 orthogonality penalty)
need a retrained model; they are listed as not measured. Per row and seed: FMD, foot skating, jerk, tracking
success, the external wrench's share of physics steps above 5 % outside pushes (and MPJPE, resets); per row
the mean and range over the seeds, beside the mocap of the same clips.

    .venv/bin/python experiments/ablation.py DATASET [--model DIR] [--split val] [--characters 8]
        [--frames 300] [--seeds 0 1] [--rows defaults 'phase filter off' ...] [--out JSON]
    .venv/bin/python experiments/ablation.py --smoke
"""

from __future__ import annotations

import argparse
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
    "raw <w_i, w_j> penalty for cos^2": "training: the Ortho-MoE penalty on normalised cosines "
                                        "(kinematic.moe.ortho_penalty) needs a retrained model",
}
METRICS = ("fmd", "foot_skating", "jerk", "success_rate", "ext_share_above", "mpjpe_mm", "resets")


def run_metrics(r: dict) -> dict:
    """The table's numbers of one ``evaluate`` result."""
    ew = (r.get("external_wrench") or {}).get("outside_push") or {}
    return {"fmd": r.get("fmd"), "foot_skating": r["foot_skating"], "jerk": r.get("jerk"),
            "success_rate": r.get("success_rate"), "ext_share_above": ew.get("share_above"),
            "mpjpe_mm": r.get("mpjpe_mm"), "resets": r.get("resets")}


def over_seeds(per_seed: dict) -> tuple[dict, dict]:
    """(mean, [min, max]) of each metric over the seeds (None where a seed has none)."""
    mean, rng = {}, {}
    for k in METRICS:
        vals = [m[k] for m in per_seed.values()]
        if any(v is None for v in vals):
            mean[k], rng[k] = None, None
            continue
        mean[k], rng[k] = float(np.mean(vals)), [float(min(vals)), float(max(vals))]
    return mean, rng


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
    ap.add_argument("--smoke", action="store_true", help="tiny synthetic dataset and untrained model (tests)")
    ap.add_argument("--work", default=None, help="folder for the smoke dataset and models")
    ap.add_argument("--out", default=None, help=f"JSON (default experiments/results/{NAME}.json; smoke: in --work)")
    args = ap.parse_args(argv)
    unknown = [r for r in args.rows if r not in ROWS]
    if unknown or len(args.seeds) < 1:
        raise PompInputError(f"rows {unknown}: expected some of {list(ROWS)}", field="rows")
    release = release_record(args.split, args.release, smoke=args.smoke)
    if args.smoke:
        from pomp_jax.eval.smoke import smoke_dataset, smoke_encoder, smoke_models, smoke_pae

        work = Path(work_dir(args))
        ds = smoke_dataset(work)
        kin = smoke_models(ds, work / "models", ("pomp",))["pomp"]
        pae = smoke_pae(ds, work / "models" / "pae_aligned.npz", kin)
        enc = smoke_encoder(ds, work / "models" / "fmd_encoder.npz")
        args.characters, args.frames = 2, 40
    else:
        if not args.dataset:
            raise PompInputError("give a prepared DATASET (or --smoke)", field="dataset")
        ds = PreparedDataset(args.dataset)
        kin, pae = Path(args.model) / "kinematic.npz", Path(args.model) / "pae_aligned.npz"
        enc = Path(args.fmd_encoder) if args.fmd_encoder else ds.path / "models" / "fmd_encoder.npz"
        if not enc.exists():
            raise PompInputError("no FMD encoder (pomp fmd-encoder DATASET ENC or --fmd-encoder)", path=enc)
    out = Path(args.out) if args.out else (Path(work_dir(args)) / f"{NAME}.json" if args.smoke
                                           else RESULTS / f"{NAME}.json")
    base = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, use_dynamics=True,
                      physics="mujoco", warmup_s=0.1 if args.smoke else EvalConfig.warmup_s)
    scorer = load_fmd_scorer(enc, ds, args.split)
    names = select_eval_clips(ds, args.split, args.characters)
    rest = foot_rest_heights(ds, names)
    rows, settings, mocap, files = {}, {}, None, None
    for row in args.rows:
        cfg = replace(base, **ROWS[row])
        gen = load_generator(kin, ds, cfg, pae_path=pae, terrain=make_terrain_for(cfg), foot_rest=rest)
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
        rows[row] = {"switched": {k: v for k, v in ROWS[row].items()}, "mean": mean, "range": rng,
                     "per_seed": per_seed, "external_wrench": wrench}
    res = {"experiment": NAME, **run_record(args, argv, "ablation.py"), "dataset": str(ds.path),
           "split": args.split, "release": release, "clips": names, "frames": args.frames,
           "seeds": list(args.seeds), "fmd_encoder": str(enc), "model_files": files, "rows": rows,
           "not_measured": NOT_MEASURED, "mocap": mocap, "rollout_setting": settings, "metrics": list(METRICS)}
    write_json(res, out, echo=False)
    print(f"[ablation] wrote {out}")
    return res


if __name__ == "__main__":
    main()

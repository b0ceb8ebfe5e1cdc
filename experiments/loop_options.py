"""How the closed loop's options change steering: the demo's path (walk, then run, around a 19.5 m loop) for
each variant and seed, C MuJoCo physics with the PD and its residual root force (``pomp demo --controller pd``),
no push.

    .venv/bin/python experiments/loop_options.py [--model DIR] [--seeds 0 1 2] [--terrain flat]
        [--variants 'simulated' 'simulated,clip=2.5' 'kinematic,clip=2.5' 'tracked:0.05,clip=2.5' ...]

A variant is ``ANCHOR[:GAIN][,clip=C]`` (``loop.LoopConfig``: ``anchor``, ``anchor_gain``, ``input_clip``) or
``kinematic-only[,clip=C]`` (no simulator). Per variant and seed: path progress (m along the path at the end), mean and
max cross-track error (m from the path), mean lag behind the desired position (m), falls, foot skating,
sim resets (``outputs.path_following``, ``outputs.rollout_metrics``). Writes
``experiments/results/loop_options.json`` (rows and their means over the seeds). ``--smoke``: a tiny untrained
model folder, 12 frames, kinematic only (tests).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, run_record, tiny_smoke_model, write_json  # noqa: E402

from pomp_jax.demo import DEFAULT_MODEL, DemoOptions, run_demo  # noqa: E402
from pomp_jax.errors import PompInputError  # noqa: E402

DEFAULT_VARIANTS = ("simulated", "simulated,clip=2.5", "kinematic", "kinematic,clip=2.5",
                    "tracked:0.05,clip=2.5", "tracked:0.2,clip=2.5")


def parse_variant(text: str) -> tuple[dict, bool]:
    """'ANCHOR[:GAIN][,clip=C]' or 'kinematic-only' -> (loop fields, kinematic_only)."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise PompInputError(f"empty variant {text!r}", field="variants")
    if parts[0] == "kinematic-only":
        fields, kin = {}, True
    else:
        anchor, _, gain = parts[0].partition(":")
        fields, kin = {"anchor": anchor}, False
        if gain:
            try:
                fields["anchor_gain"] = float(gain)
            except ValueError:
                raise PompInputError(f"variant {text!r}: gain {gain!r} is not a number", field="variants") from None
    for p in parts[1:]:
        key, _, value = p.partition("=")
        if key != "clip" or not value:
            raise PompInputError(f"variant {text!r}: {p!r}; expected clip=C", field="variants")
        try:
            fields["input_clip"] = float(value)
        except ValueError:
            raise PompInputError(f"variant {text!r}: clip {value!r} is not a number", field="variants") from None
    return fields, kin


def one_run(model: Path, variant: str, seed: int, terrain: str, frames: int, work: Path) -> dict:
    fields, kin = parse_variant(variant)
    r = run_demo(DemoOptions(model=model, out=work / "run", frames=frames, seed=seed, terrain=terrain,
                             bump_impulse=0.0, kinematic_only=kin, video="none", loop_fields=fields, controller="pd",
                             chunk=min(60, frames)), log=lambda *a: None)
    m = r.metrics
    follow = m["path_following"]["mean"]
    return {"variant": variant, "seed": seed, **{k: follow[k] for k in ("progress_m", "cross_track_mean_m",
                                                                      "cross_track_max_m", "lag_mean_m")},
            "path_length_m": follow["path_length_m"], "falls": m["falls"],
            "foot_skating_mps": m["mean"]["foot_skating_mps"], "sim_resets": m["mean"]["failed_frames"]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(DEFAULT_MODEL))
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--frames", type=int, default=480)
    ap.add_argument("--out", default=None)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    for v in args.variants:
        parse_variant(v)                                  # fail before any run
    work = Path(tempfile.mkdtemp(prefix="loopopt-"))
    model = Path(args.model)
    if args.smoke:
        model = tiny_smoke_model(work / "model")
        args.variants, args.seeds, args.frames = ["kinematic-only"], [0], 12
    rows = []
    for v in args.variants:
        for s in args.seeds:
            rows.append(one_run(model, v, s, args.terrain, args.frames, work))
            print(f"[loop_options] {v:24s} seed {s}: progress {rows[-1]['progress_m']:5.1f} m, cross-track "
                  f"{rows[-1]['cross_track_mean_m']:.2f} m, falls {rows[-1]['falls']}", flush=True)
    keys = ("progress_m", "cross_track_mean_m", "cross_track_max_m", "lag_mean_m", "falls", "foot_skating_mps",
            "sim_resets")
    means = {v: {k: sum(r[k] for r in rows if r["variant"] == v) / len(args.seeds) for k in keys}
             for v in args.variants}
    res = {"rows": rows, "means": means, "model": str(model), "terrain": args.terrain, "frames": args.frames,
           **run_record(args, argv, "loop_options.py")}
    out = Path(args.out) if args.out else (work / "loop_options.json" if args.smoke else RESULTS / "loop_options.json")
    write_json(res, out, echo=False)
    print(f"[loop_options] wrote {out}")
    return res


if __name__ == "__main__":
    main()

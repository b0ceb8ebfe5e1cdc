"""Tracking quality of the offline replay (``pomp simulate``) on validation clips: MPJPE and success rate.

For each clip (retargeted once), the C MuJoCo PD replay runs with each ``--bounds`` value of the residual
root bound (body weights). Reported per content group: MPJPE (mm, mean over frames and simulated joints
against the mocap, world frame), frame success rate (frames not reset), clip success rate (clips without any
reset, PHC's criterion: no joint ever > 0.5 m off), retargeting residual (mm).

    .venv/bin/python experiments/table3_tracking.py /tmp/bandai2-sim --split val --per-content 4 \
        --all-of walk run --bounds 1.0 0.0 --out /tmp/table3.json
    .venv/bin/python experiments/table3_tracking.py /tmp/bandai2-sim --split train --every 8 ...
    .venv/bin/python experiments/table3_tracking.py --retarget-residual /work/shared/data
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import run_record  # noqa: E402
from pomp_jax.motion.dataset import PreparedDataset  # noqa: E402
from pomp_jax.sim.dataset_sim import choose_reference_clip, prepare_config  # noqa: E402
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer, SimulateConfig  # noqa: E402
from pomp_jax.sim.wrench import pooled_summary  # noqa: E402
from pomp_jax.eval.clips import recorded_clips  # noqa: E402
from pomp_jax.eval.release import release_record  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", nargs="?", default=None)
    ap.add_argument("--split", default="val")
    ap.add_argument("--per-content", type=int, default=4, help="clips per content label (others)")
    ap.add_argument("--all-of", nargs="*", default=["walk", "run"], help="content prefixes taken in full")
    ap.add_argument("--every", type=int, default=1, help="take every N-th clip of each content (a subsample of "
                    "a large split, e.g. train)")
    ap.add_argument("--bounds", type=float, nargs="+", default=[ASSISTED_PD.root_bound, 0.0])
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="SimulateConfig overrides, e.g. interpolate_targets=false substeps=6")
    ap.add_argument("--mpc", nargs="*", default=[], metavar="KEY=VALUE",
                    help="the MPC's parameters with --set controller=mpc (sim.mpc.MPCConfig fields, as pomp simulate "
                         "--mpc)")
    ap.add_argument("--smoke", action="store_true", help="the tiny synthetic dataset of the other smoke modes, "
                    "no retargeting fit (retarget_steps=0): checks the script in seconds; numbers mean nothing")
    ap.add_argument("--work", default=None, help="smoke dataset folder (default: a temp dir)")
    ap.add_argument("--out", default=None, help="JSON: per-clip rows, the summary table and the run's settings")
    ap.add_argument("--release", default=None,
                    help="the git tag this run is a release of; --split test needs clean code at a tag")
    args = ap.parse_args(argv)
    release = release_record(args.split, args.release, smoke=args.smoke)
    record = run_record(args, argv, "table3_tracking.py")      # at the start: the code that runs
    if args.smoke:
        import tempfile

        from pomp_jax.eval.smoke import smoke_dataset

        ds = smoke_dataset(Path(args.work or tempfile.mkdtemp(prefix="pomp-smoke-")))
        args.set = ["retarget_steps=0", *args.set]
    elif args.dataset is None:
        raise SystemExit("table3_tracking.py: give a prepared DATASET folder (or --smoke)")
    else:
        ds = PreparedDataset(args.dataset)
    sim_cfg = simulate_overrides(args.set)
    if args.mpc:
        from pomp_jax.sim.replay import mpc_config
        sim_cfg = replace(sim_cfg, mpc=mpc_config(args.mpc))
    clips = ds.manifest["clips"]
    by: dict[str, list[str]] = {}
    for n in recorded_clips(ds, args.split):      # recorded motion: not the perturbed episodes or terrain variants
        by.setdefault(clips[n]["labels"].get("content", "?"), []).append(n)
    names = []
    for c, ns in sorted(by.items()):
        names += (ns if any(c.startswith(p) for p in args.all_of) else ns[: args.per_content])[:: args.every]
    if not names:
        raise SystemExit(f"table3_tracking.py: no clips of split {args.split!r} match --all-of {args.all_of} / "
                         f"--per-content {args.per_content}")
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    cache: dict = {}
    reps = {b: ClipReplayer(ds.skeleton(), ds.fps, ref, replace(sim_cfg, root_bound=b), cache=cache)
            for b in args.bounds}
    pc = prepare_config(ds)
    rows, wrenches = [], {}
    t0 = time.perf_counter()
    for i, n in enumerate(names):
        a = ds.clip(n, ["local_rotations", "local_translations", "contacts"])
        for b, rep in reps.items():
            r = rep.replay(n, a["local_rotations"], a["local_translations"], pc, a["contacts"])
            rows.append({"clip": n, "content": clips[n]["labels"].get("content"), "bound": b, "frames": r.frames,
                         "mpjpe_mm": r.mpjpe_mm, "failures": r.failures, "retarget_mm": r.retarget_rms_mm,
                         "seconds": r.seconds, "external_wrench": r.external_wrench})
            wrenches[(n, b)] = r.wrench
        print(f"[{i + 1}/{len(names)}] {n}: " + ", ".join(
            f"b={x['bound']:g} {x['mpjpe_mm']:.1f} mm {x['failures']} resets" for x in rows[-len(reps):]) +
            f" ({time.perf_counter() - t0:.0f} s)", flush=True)
    summary = summarise(rows, args.bounds, wrenches)
    table = ["| content | bound | clips | frames | MPJPE (mm) | frame success | clip success | retarget (mm) |",
             "|---|---|---|---|---|---|---|---|"]
    table += [f"| {g['content']} | {g['bound']:g} | {g['clips']} | {g['frames']} | {g['mpjpe_mm']:.1f} | "
              f"{100 * g['frame_success']:.2f} % | {100 * g['clip_success']:.1f} % | {g['retarget_mm']:.2f} |"
              for g in summary]
    print("\n" + "\n".join(table))
    res = {"experiment": "table3", **record, "dataset": str(ds.path),
           "split": args.split, "release": release, "every": args.every, "set": list(args.set),
           "mpc": list(args.mpc), "summary": summary,
           "table": "\n".join(table), "rows": rows}
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
    return res


def summarise(rows: list[dict], bounds: list[float], wrenches: dict | None = None) -> list[dict]:
    """Per content group (each content, "ALL", "walk+run") and bound: clips, frames, frame-weighted MPJPE (mm)
    and retargeting residual (mm), frame success (frames not reset) and clip success (clips without a reset);
    with ``wrenches`` ((clip, bound) -> ``sim.wrench.Wrench`` of the replay) the external wrench on the root over
    the group's physics steps (``external_wrench``)."""
    out = []
    groups = sorted({r["content"] for r in rows}) + ["ALL", "walk+run"]
    for g in groups:
        for b in bounds:
            sel = [r for r in rows if r["bound"] == b and (g == "ALL" or r["content"] == g or
                                                            (g == "walk+run" and r["content"].startswith(("walk", "run"))))]
            if not sel:
                continue
            fr = sum(r["frames"] for r in sel)
            out.append({"content": g, "bound": b, "clips": len(sel), "frames": fr,
                        "mpjpe_mm": sum(r["mpjpe_mm"] * r["frames"] for r in sel) / fr,
                        "frame_success": 1 - sum(r["failures"] for r in sel) / fr,
                        "clip_success": float(np.mean([r["failures"] == 0 for r in sel])),
                        "retarget_mm": sum(r["retarget_mm"] * r["frames"] for r in sel) / fr})
            if wrenches:
                out[-1]["external_wrench"] = pooled_summary(wrenches[(r["clip"], b)] for r in sel)
    return out


def simulate_overrides(items: list[str]) -> SimulateConfig:
    """``SimulateConfig`` with ``FIELD=VALUE`` overrides (bool, int, float or str fields)."""
    from dataclasses import fields

    types = {f.name: f.type for f in fields(SimulateConfig)}
    changes = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in types or types[key] not in ("bool", "int", "float", "str", "float | None",
                                                             "str | None"):
            simple = sorted(k for k, t in types.items() if t in ("bool", "int", "float", "str"))
            raise SystemExit(f"--set {item!r}: expected FIELD=VALUE with FIELD one of {simple}")
        t = types[key]
        if t == "bool":
            if value.lower() not in ("true", "false", "1", "0"):
                raise SystemExit(f"--set {item!r}: expected true or false")
            changes[key] = value.lower() in ("true", "1")
        elif t == "int":
            changes[key] = int(value)
        elif t.startswith("float"):
            changes[key] = float(value)
        else:
            changes[key] = value
    return replace(ASSISTED_PD, **changes)          # the PD replay unless --set controller=mpc fit_feet=true


def retarget_residuals(data_root: str, frames: int = 120) -> list[dict]:
    """Retargeting RMS residual (mm) of ``retarget_frames`` on one real clip of each skeleton family."""
    from pomp_jax.motion.bvh import read_bvh
    from pomp_jax.motion.canonical import canonicalize
    from pomp_jax.motion.deepmimic import read_deepmimic
    from pomp_jax.motion.skeleton import fk_clip
    from pomp_jax.sim.character import build_character
    from pomp_jax.sim.retarget import retarget_frames

    root = Path(data_root)
    sources = [
        ("CMU 31", lambda: canonicalize(read_bvh(root / "cmu/cmu31-120fps/131_01.bvh"))),
        ("Daz 43", lambda: canonicalize(read_bvh(root / "cmu/daz43-60fps/08_04_60fps.bvh", fps=60.0))),
        ("DeepMimic 15", lambda: canonicalize(read_deepmimic(root / "deepmimic/motions/humanoid3d_walk.txt",
                                                             root / "deepmimic/characters/humanoid3d.txt"),
                                              forward="+x")),
    ]
    out = []
    for label, load in sources:
        t0 = time.perf_counter()
        clip = load()
        rot = np.asarray(clip.rotations, np.float64)[:frames]
        tr = np.asarray(clip.translations, np.float64)[:frames]
        sk = clip.skeleton.replace(offsets=tr[0])
        ch = build_character(sk, ref_rotations=rot[0])
        world = fk_clip(clip.replace(rotations=rot, translations=tr)).astype(np.float64)
        sim_j = [j for j, k in enumerate(ch.kinds) if k != "above"]
        fixed = np.array([k == "fixed" for k in ch.kinds])
        init = np.where(fixed[None, :, None], ch.ref_rotations[None], rot)
        _, _, rms = retarget_frames(ch, world[:, sim_j], world[:, ch.root], init, offsets=tr)
        out.append({"skeleton": label, "joints": sk.num_joints, "frames": len(rot), "fps": clip.fps,
                    "rms_mm_mean": float(1000 * rms.mean()), "rms_mm_max": float(1000 * rms.max()),
                    "welded": int(fixed.sum()), "seconds": time.perf_counter() - t0})
        print(out[-1], flush=True)
    return out


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--retarget-residual":   # --retarget-residual DATA_ROOT
        retarget_residuals(sys.argv[2] if len(sys.argv) > 2 else "/work/shared/data")
        raise SystemExit(0)
    main()

"""Bump reactions graded in the closed loop: ``pomp demo`` walking on flat ground, pushed sideways on the pelvis with
impulses of increasing size, over seeds, for each controller (issue 19 item 5: small pushes recovered, large
pushes fall).

    .venv/bin/python experiments/closed_loop_push.py [--model DIR] [--controllers mpc pd] \
        [--impulses 0 20 40 60 90 120 180] [--seeds 1 2 3] [--frames 360] [--bump-frame 150] [--workers 2] \
        [--out experiments/results/closed_loop/push_grading.json] [--plot docs/figures/closed_loop_push.png]

Each run is ``demo.run_demo`` with the demo's own push (``DemoOptions.bump_impulse`` N s over ``bump_seconds``,
to the left of the facing direction, on the root body), walking only (``run_from`` 1), no video. Per run: whether
the root went below half its standing height after the push (``outputs.rollout_metrics``' fall), when, the
lowest root height after the push, the joints' mean distance from the loop's target (peak after the push and
the mean of the last 30 frames: back on the target or not), path progress and the external wrench outside the
push. Per controller and impulse: the share of seeds that fell. ``--smoke``: a tiny untrained model, 2 runs of 12
frames (tests).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, run_record, tiny_smoke_model, write_json  # noqa: E402


def one_run(job: dict) -> dict:
    """One pushed demo run (``job``: model, controller, impulse, seed, frames, bump_frame, out); its row."""
    import numpy as np

    from pomp_jax.demo import DemoOptions, run_demo

    opts = DemoOptions(model=Path(job["model"]), out=Path(job["out"]), frames=job["frames"], seed=job["seed"],
                       run_from=1.0, terrain="flat", video="none", controller=job["controller"],
                       bump_frame=job["bump_frame"], bump_impulse=job["impulse"])
    res = run_demo(opts, log=lambda *a: None)
    m, a = res.metrics, res.arrays
    c = m["per_character"][0]
    b = job["bump_frame"]
    gap = np.linalg.norm(a["sim_positions"][0] - a["target_positions"][0], axis=-1).mean(-1)      # (F,) m
    after = slice(min(b, len(gap) - 1), None)
    ew = (m["external_wrench"] or {}).get("outside_push") or {}
    fall = c["first_fall_frame"]
    return {"controller": job["controller"], "impulse_ns": job["impulse"], "seed": job["seed"],
            "fell_after_push": bool(c["fell"] and fall is not None and fall >= b), "fell": bool(c["fell"]),
            "first_fall_frame": fall, "fallen_frames": c["fallen_frames"],
            "min_root_height_after_push_m": float(a["root_pos"][0, after, 1].min()),
            "gap_peak_after_push_m": float(gap[after].max()), "gap_end_m": float(gap[-30:].mean()),
            "progress_m": m["path_following"]["mean"]["progress_m"],
            "wrench_share_above_outside_push": ew.get("share_above"), "root_bound": m["root_bound"],
            "frames_per_second": m["frames_per_second"], "command": None, "code": m["code"]}


def grade(rows: list[dict]) -> dict:
    """{controller: {impulse: {"runs", "fell", "fell_share", "gap_end_m_mean"}}} (falls after the push)."""
    out: dict = {}
    for r in rows:
        g = out.setdefault(r["controller"], {}).setdefault(f"{r['impulse_ns']:g}", {"runs": 0, "fell": 0, "gap": []})
        g["runs"] += 1
        g["fell"] += int(r["fell_after_push"])
        g["gap"].append(r["gap_end_m"])
    for per in out.values():
        for g in per.values():
            gaps = g.pop("gap")
            g["fell_share"] = g["fell"] / g["runs"]
            g["gap_end_m_mean"] = sum(gaps) / len(gaps)
    return out


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    for ctl, per in summary.items():
        xs = sorted(per, key=float)
        ax.plot([float(x) for x in xs], [per[x]["fell_share"] for x in xs], "o-", label=ctl)
    ax.set_xlabel("push on the pelvis (N s over 0.1 s)")
    ax.set_ylabel("share of seeds that fell")
    ax.set_ylim(-0.05, 1.05)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    ap.add_argument("--controllers", nargs="+", default=["mpc", "pd"], choices=["mpc", "pd"])
    ap.add_argument("--impulses", nargs="+", type=float, default=[0, 20, 40, 60, 90, 120, 180])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=360)
    ap.add_argument("--bump-frame", type=int, default=150)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(RESULTS / "closed_loop" / "push_grading.json"))
    ap.add_argument("--plot", default=None)
    ap.add_argument("--smoke", action="store_true", help="a tiny untrained model, 2 runs of 12 frames")
    args = ap.parse_args(argv)
    from pomp_jax.demo import DEFAULT_MODEL

    with tempfile.TemporaryDirectory() as work:
        model = args.model or str(DEFAULT_MODEL)
        if args.smoke:
            model = str(tiny_smoke_model(Path(work) / "tiny"))
            args.controllers, args.impulses, args.seeds, args.frames, args.bump_frame = ["pd"], [0, 30], [0], 12, 4
        jobs = [{"model": model, "controller": c, "impulse": float(j), "seed": s, "frames": args.frames,
                 "bump_frame": args.bump_frame, "out": str(Path(work) / f"{c}_{j:g}_{s}")}
                for c in args.controllers for j in args.impulses for s in args.seeds]
        if args.workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
                rows = list(pool.map(one_run, jobs))
        else:
            rows = [one_run(j) for j in jobs]
    summary = grade(rows)
    for ctl, per in summary.items():
        print(ctl, "  ".join(f"{k} N s: {g['fell']}/{g['runs']} fell, gap {g['gap_end_m_mean']:.2f} m"
                             for k, g in sorted(per.items(), key=lambda kv: float(kv[0]))))
    rec = {**run_record(args, argv, "closed_loop_push.py"), "rows": rows, "summary": summary}
    write_json(rec, args.out, echo=False)
    if args.plot:
        plot(summary, Path(args.plot))
    return rec


if __name__ == "__main__":
    main()

"""Bumps of increasing impulse on replayed clips: the share of episodes that recover without falling, that
fall and get back up, and that stay down (issue 8 item 5; docs/physics.md).

For each impulse magnitude, the same base clips and the same random draws (body part, direction, time, from
``PerturbConfig``'s distributions with seed ``--seed``) are used, only the magnitude changes, so the curves are
paired. Get-ups use the dataset's get-up clips (DeepMimic's, prepared onto the training skeleton).

    .venv/bin/python experiments/perturb_sweep.py /tmp/b2pert --impulses 0 50 100 150 200 300 \
        --clips 8 --out /tmp/perturb_sweep.json --plot docs/figures/perturb_sweep.png
    .venv/bin/python experiments/perturb_sweep.py DATASET --smoke      # 2 clips x 2 impulses, no get-up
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

from pomp_jax.motion.dataset import PreparedDataset  # noqa: E402
from pomp_jax.sim.perturb_dataset import base_clips, getup_clips, getup_targets  # noqa: E402
from pomp_jax.sim.perturb_replay import PerturbConfig, PullDistribution, run_episode  # noqa: E402
from pomp_jax.sim.dataset_sim import choose_reference_clip  # noqa: E402
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer, SimulateConfig  # noqa: E402

OUTCOMES = ("recovered", "got-up", "stayed-down", "fell")


def sweep(path: str, impulses: list[float], clips: int, seed: int, getup: bool, sim_cfg: SimulateConfig,
          contents: tuple[str, ...], progress: bool = True, free_root_bounds: tuple[float, ...] = (0.0,)) -> dict:
    """One run per (free root bound, impulse); shares keyed "bound/impulse" and, for the first bound, "impulse"."""
    ds = PreparedDataset(path)
    cfg = PerturbConfig(seed=seed, contents=contents, getup=getup, pull=PullDistribution(probability=0.0))
    bases = base_clips(ds, cfg)
    if not bases:
        raise SystemExit(f"no base clips with contents {contents} in {path}")
    idx = np.unique(np.round(np.linspace(0, len(bases) - 1, min(clips, len(bases)))).astype(int))
    bases = [bases[i] for i in idx]
    ref = ds.clip(choose_reference_clip(ds, sim_cfg.reference_clip), ["local_rotations"])["local_rotations"][0]
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, sim_cfg)
    names = getup_clips(ds) if getup else {}
    getups = {face: getup_targets(ds, n, ref, sim_cfg) for face, n in names.items()}
    rows = []
    t0 = time.perf_counter()
    for ci, base in enumerate(bases):
        a = ds.clip(base, ["local_rotations", "local_translations", "contacts"])
        t = rep.targets(base, a["local_rotations"], a["local_translations"], a["contacts"])
        for b in free_root_bounds:
            cb = replace(cfg, free_root_bound=float(b))
            for J in impulses:
                ep = run_episode(rep, t, cb, np.random.default_rng([seed, ci]), getups, impulse_ns=float(J))
                rows.append({"clip": base, "free_root_bound": float(b), "impulse_ns": float(J), "outcome": ep.outcome,
                             "face": ep.face, "frames": int(len(ep.qpos)), "bump": ep.record["bump"]})
                if progress:
                    print(f"[{ci + 1}/{len(bases)}] {base} bound {b:g} J={J:g} N s: {ep.outcome} "
                          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    table = {}
    for b in free_root_bounds:
        for J in impulses:
            rs = [r for r in rows if r["impulse_ns"] == float(J) and r["free_root_bound"] == float(b)]
            sh = {o: sum(r["outcome"] == o or (o == "recovered" and r["outcome"] == "unperturbed")
                         for r in rs) / len(rs) for o in OUTCOMES}
            table[f"{float(b)}/{float(J)}"] = sh
            if b == free_root_bounds[0]:
                table[str(float(J))] = sh
    return {"dataset": str(path), "impulses_ns": impulses, "free_root_bounds": list(free_root_bounds),
            "clips": bases, "seed": seed, "getup_clips": names,
            "sim_config": {"root_bound": sim_cfg.root_bound, "substeps": sim_cfg.substeps},
            "perturb_config": {"fall_height": cfg.fall_height,
                               "getup_root_bound": cfg.getup_root_bound},
            "shares": table, "rows": rows, "seconds": time.perf_counter() - t0}


def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = [float(j) for j in result["impulses_ns"]]
    bounds = result.get("free_root_bounds", [0.0])
    fig, axes = plt.subplots(1, len(bounds), figsize=(4.2 * len(bounds), 3.5), squeeze=False, sharey=True)
    colours = {"recovered": "tab:green", "got-up": "tab:blue", "stayed-down": "tab:red", "fell": "tab:gray"}
    for ax, b in zip(axes[0], bounds):
        bottom = np.zeros(len(xs))
        for o in OUTCOMES:
            v = np.array([result["shares"][f"{float(b)}/{x}"][o] for x in xs])
            if v.any():
                ax.bar(range(len(xs)), v, bottom=bottom, color=colours[o], label=o)
                bottom += v
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_xlabel("bump impulse (N s)")
        ax.set_title(f"residual root bound after the bump: {b:g} mg", fontsize=9)
    axes[0][0].set_ylabel(f"share of {len(result['clips'])} episodes")
    axes[0][-1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--impulses", type=float, nargs="+", default=[0.0, 50.0, 100.0, 150.0, 200.0, 300.0])
    ap.add_argument("--clips", type=int, default=8)
    ap.add_argument("--contents", nargs="+", default=["walk", "run"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--free-root-bounds", type=float, nargs="+", default=[0.0],
                    help="residual root bound(s) after the bump, body weights (one panel each)")
    ap.add_argument("--no-getup", action="store_true")
    ap.add_argument("--retarget-steps", type=int, default=SimulateConfig.retarget_steps)
    ap.add_argument("--smoke", action="store_true", help="2 clips x 2 impulses, no get-up, no retargeting")
    ap.add_argument("--out", default=None)
    ap.add_argument("--plot", default=None)
    args = ap.parse_args(argv)
    sim_cfg = replace(ASSISTED_PD, retarget_steps=args.retarget_steps)     # the episodes run the assisted PD
    if args.smoke:
        args.impulses, args.clips, args.no_getup = [0.0, 300.0], 2, True
        sim_cfg = replace(sim_cfg, retarget_steps=0)
    res = sweep(args.dataset, args.impulses, args.clips, args.seed, not args.no_getup, sim_cfg,
                tuple(args.contents), free_root_bounds=tuple(args.free_root_bounds))
    print("bound (mg) / impulse (N s) | " + " | ".join(OUTCOMES))
    for j, sh in res["shares"].items():
        if "/" in j:
            print(f"{j} | " + " | ".join(f"{100 * sh[o]:.0f} %" for o in OUTCOMES))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
    if args.plot:
        plot(res, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

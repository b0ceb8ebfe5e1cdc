"""Calibrate the default PD gains on a few training clips of a prepared dataset (C MuJoCo rollouts).

Procedure (docs/physics.md, "PD gain calibration"):
- targets: each clip's canonical rotations with welded joints at the reference (no retargeting, so the score
  isolates PD tracking), flat ground at the feet's contact height, the replay's reference velocities as
  moving set points (``SimulateConfig.track_velocity``), residual root bound ``--root-bound``;
- kd = 2 zeta sqrt(kp M_dd) per dof (``PDConfig.damping_ratio`` = zeta, M_dd = joint-space inertia at the
  reference pose), so only kp is searched;
- score = mean joint position error (mm) between the simulated bodies and the target pose's bodies over all
  frames, + ``--fail-penalty`` mm per failed (reset) frame;
- the residual root force/torque PD gains are searched as two more groups (``root_pos``, ``root_rot``; their
  kd from the same damping ratio with the body mass / root rotational inertia);
- coordinate search: for each joint group in turn, try kp x {0.25, 0.5, 1, 2, 4} of the current value and
  keep the best; ``--rounds`` passes.

    .venv/bin/python experiments/calibrate_pd.py /tmp/bandai2-sim --clips 6 --rounds 1
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pomp_jax.motion.dataset import PreparedDataset  # noqa: E402
from pomp_jax.motion.skeleton import fk_clip  # noqa: E402
from pomp_jax.motion.types import Clip  # noqa: E402
from pomp_jax.sim.character import C2M  # noqa: E402
from pomp_jax.sim.pd import PDConfig  # noqa: E402
from pomp_jax.sim.pose import poses_to_qpos_np  # noqa: E402
from pomp_jax.sim.dataset_sim import choose_reference_clip  # noqa: E402
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer, SimulateConfig  # noqa: E402

PATTERNS = ("walk", "run", "wave", "raise", "dash", "kick", "jump", "dance")


def pick_clips(ds: PreparedDataset, n: int) -> list[str]:
    """Up to ``n`` training clips, round-robin over content patterns (walk, run, wave, ...)."""
    names = ds.clip_names("train")
    out: list[str] = []
    buckets = [[c for c in names if p in c] for p in PATTERNS]
    while len(out) < n and any(buckets):
        for b in buckets:
            if b and len(out) < n:
                out.append(b.pop(0))
    return out or names[:n]


def load(ds: PreparedDataset, names: list[str]):
    out = []
    for n in names:
        a = ds.clip(n, ["local_rotations", "local_translations", "contacts"])
        rot, tr = a["local_rotations"].astype(np.float64), a["local_translations"].astype(np.float64)
        out.append((n, rot, tr, a["contacts"]))
    return out


def evaluate(ds: PreparedDataset, clips, ref_rot: np.ndarray, cfg: SimulateConfig) -> tuple[float, float, int]:
    """(mean error mm, score, failed frames) of PD tracking over ``clips``."""
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref_rot, cfg)
    errs, fails = [], 0
    for _, rot, tr, con in clips:
        ch, model, pm, runner, geoms = rep.setup(tr[0])
        world = fk_clip(Clip(rep.sk, rot, tr, rep.fps)).astype(np.float64)
        fixed = np.array([k == "fixed" for k in ch.kinds])
        tq = poses_to_qpos_np(pm, world[:, ch.root], np.where(fixed[None, :, None], ch.ref_rotations[None], rot))
        tq[:, 2] -= rep.ground_height(ch, model, tq, con)
        sim_j = [j for j, k in enumerate(ch.kinds) if k != "above"]
        bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, rep.sk.names[j]) for j in sim_j])
        d = mujoco.MjData(model)

        def kin(q):
            out = np.empty((len(q), len(bodies), 3))
            for i, qi in enumerate(q):
                d.qpos[:] = qi
                mujoco.mj_kinematics(model, d)
                out[i] = d.xpos[bodies] @ C2M
            return out

        ref = kin(tq)
        q, _, failed, _ = rep.track(runner, bodies, tq, ref)
        errs.append(np.linalg.norm(kin(q) - ref, axis=-1).mean(-1))
        fails += int(failed.sum())
    e = 1000 * float(np.mean(np.concatenate(errs)))
    return e, e, fails


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--clips", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--root-bound", type=float, default=ASSISTED_PD.root_bound)
    ap.add_argument("--damping-ratio", type=float, default=1.0)
    ap.add_argument("--fail-penalty", type=float, default=20.0, help="mm added to the score per failed frame")
    ap.add_argument("--factors", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0, 4.0])
    ap.add_argument("--out", default=None, help="write the table as JSON here")
    args = ap.parse_args(argv)

    ds = PreparedDataset(args.dataset)
    names = pick_clips(ds, args.clips)
    clips = load(ds, names)
    ref_rot = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    frames = sum(len(c[1]) for c in clips)
    print(f"clips ({frames} frames): {names}", flush=True)
    base = replace(ASSISTED_PD, root_bound=args.root_bound)          # the PD's gains: the PD replay
    d0 = PDConfig()
    gains = {g: kp for g, kp, _ in d0.gains}
    gains.update(root_pos=d0.root_kp_pos, root_rot=d0.root_kp_rot)
    table = []

    def score(g: dict[str, float]) -> tuple[float, float, int]:
        pd = replace(base.pd, gains=tuple((k, float(v), 0.0) for k, v in g.items() if not k.startswith("root")),
                     damping_ratio=args.damping_ratio, root_kp_pos=float(g["root_pos"]),
                     root_kp_rot=float(g["root_rot"]))
        t0 = time.perf_counter()
        e, _, f = evaluate(ds, clips, ref_rot, replace(base, pd=pd))
        s = e + args.fail_penalty * f
        table.append({"gains": dict(g), "error_mm": round(e, 2), "failed_frames": f, "score": round(s, 2)})
        print(f"  {json.dumps({k: round(v) for k, v in g.items()})}: error {e:.1f} mm, failed {f}, "
              f"score {s:.1f} ({time.perf_counter() - t0:.1f} s)", flush=True)
        return e, s, f

    best = score(gains)[1]
    for r in range(args.rounds):
        for group in list(gains):
            start = gains[group]
            for fct in args.factors:
                if fct == 1.0:
                    continue
                trial = dict(gains, **{group: start * fct})
                s = score(trial)[1]
                if s < best:
                    best, gains = s, trial
            print(f"round {r} group {group}: kp {gains[group]:.0f} (score {best:.1f})", flush=True)
    print("chosen gains (kp N m/rad, kd = 2 zeta sqrt(kp M_dd)):", {k: round(v) for k, v in gains.items()})
    if args.out:
        Path(args.out).write_text(json.dumps({"clips": names, "frames": frames, "root_bound": args.root_bound,
                                              "damping_ratio": args.damping_ratio, "chosen": gains,
                                              "table": table}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

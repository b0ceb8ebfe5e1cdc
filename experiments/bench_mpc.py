"""Cost of the sampling MPC per character-frame: C MuJoCo rollouts (``sim.mpc.track_mpc``, one character) against MJX
(``sim.mpc_mjx.track``, B characters in one jitted call), beside the plain PD on the same clip (``ClipReplayer.track``,
the same plant, no root assist), with the tracking each gets (issue 19 items 2 and 5).

    .venv/bin/python experiments/bench_mpc.py [--dataset DS --clip NAME] [--frames 30] [--batches 1 8]
        [--mpc samples=32 horizon=24] [--out JSON]

The clip: a clip of a prepared dataset (``--dataset``, ``--clip``; default its first clip) replayed as ``pomp
simulate``'s defaults prepare it (retargeting, placement, refitted feet), or a synthetic 60 fps walk without a
dataset. Every character of an MJX batch tracks that clip with its own seed. Printed and written (``--out``): per
engine and batch, wall seconds of the first call (MJX: compilation included) and of a second call, ms per
character-frame of the second, reset frames, MPJPE of the simulated tracked bodies against the mocap (mm), and the
external wrench's maximum (must be 0).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import run_record, write_json  # noqa: E402

NAME = "bench_mpc"


def clip_targets(dataset: str | None, clip: str | None, frames: int):
    """(the ``ClipReplayer``, its ``Targets`` of the clip, the PD's kp (nv,), fps, substeps, fail distance, the clip's
    name)."""
    import numpy as np

    from pomp_jax.motion.dataset import PreparedDataset, prepare
    from pomp_jax.sim.dataset_sim import choose_reference_clip
    from pomp_jax.sim.replayer import ClipReplayer, SimulateConfig
    cfg = SimulateConfig()
    if dataset is None:
        from pomp_jax.motion.bvh import write_bvh
        from pomp_jax.motion.synthetic import synthetic_walk
        root = Path(tempfile.mkdtemp(prefix="bench_mpc_"))
        (root / "src").mkdir()
        seconds = max(2.0, (frames + 1) / 60.0)
        write_bvh(root / "src" / "walk_normal_000.bvh",
                  synthetic_walk(seconds=seconds, fps=60.0, speed_mps=1.0, name="walk_normal_000"))
        prepare(root / "src", root / "ds", progress=False)
        dataset, cfg = str(root / "ds"), replace(cfg, retarget_steps=0)
    ds = PreparedDataset(dataset)
    name = clip or ds.clip_names()[0]
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, cfg)
    t = rep.targets(name, *(a[k][:frames] for k in ("local_rotations", "local_translations", "contacts")))
    return rep, t, np.asarray(t.runner.controller.kp, np.float64), float(ds.fps), cfg.substeps, cfg.fail_distance, name


def tracking(model, body_ids, qpos, ref_world) -> float:
    """MPJPE (mm) of the tracked bodies of simulated ``qpos`` (F, nq) against ``ref_world`` (F, B, 3) canonical."""
    import mujoco
    import numpy as np

    from pomp_jax.sim.character import C2M
    d = mujoco.MjData(model)
    err = []
    for q, r in zip(qpos, ref_world):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        err.append(np.linalg.norm(d.xpos[body_ids] @ C2M - r, axis=-1).mean())
    return float(1000 * np.mean(err))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default=None, help="prepared dataset (default: a synthetic walk)")
    ap.add_argument("--clip", default=None, help="clip name (default: the dataset's first)")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 8],
                    help="MJX batch sizes (characters); none: no MJX rows")
    ap.add_argument("--mpc", nargs="*", default=[], metavar="KEY=VALUE", help="MPCConfig overrides")
    ap.add_argument("--no-c", action="store_true", help="skip the C MuJoCo engine")
    ap.add_argument("--out", default=None, help="write the JSON here")
    args = ap.parse_args(argv)

    import numpy as np

    from pomp_jax.sim import mpc, mpc_mjx
    from pomp_jax.sim.replay import mpc_config
    config = mpc_config(args.mpc)
    rep, t, kp, fps, K, fail, name = clip_targets(args.dataset, args.clip, args.frames)
    F = len(t.target_qpos)
    rows = []
    t0 = time.perf_counter()
    q, _, failed, wr = rep.track(t.runner, t.body_ids, t.target_qpos, t.ref)     # the plain PD, the same plant
    wall = time.perf_counter() - t0
    rows.append({"engine": "pd", "batch": 1, "first_call_s": wall, "second_call_s": wall,
                 "ms_per_character_frame": 1000 * wall / (F - 1), "reset_frames": int(failed.sum()),
                 "mpjpe_mm": tracking(t.model, t.body_ids, q, t.ref),
                 "wrench_max": float(max(np.max(wr.force, initial=0), np.max(wr.torque, initial=0)))})
    print(rows[-1], flush=True)
    if not args.no_c:
        t0 = time.perf_counter()
        q, _, failed, wr, _ = mpc.track_mpc(t.model, kp, t.target_qpos, t.ref, t.body_ids, t.geoms, fps, K, fail,
                                            config)
        wall = time.perf_counter() - t0
        rows.append({"engine": "c", "batch": 1, "first_call_s": wall, "second_call_s": wall,
                     "ms_per_character_frame": 1000 * wall / (F - 1), "reset_frames": int(failed.sum()),
                     "mpjpe_mm": tracking(t.model, t.body_ids, q, t.ref),
                     "wrench_max": float(max(np.max(wr.force, initial=0), np.max(wr.torque, initial=0)))})
        print(rows[-1], flush=True)
    for b in args.batches:
        qs, refs = np.repeat(t.target_qpos[None], b, 0), np.repeat(t.ref[None], b, 0)
        walls = []
        for _ in range(2):
            t0 = time.perf_counter()
            out = mpc_mjx.track(t.model, kp, qs, refs, t.body_ids, t.geoms, fps, K, fail, config)
            walls.append(time.perf_counter() - t0)
        rows.append({"engine": "mjx", "batch": b, "first_call_s": walls[0], "second_call_s": walls[1],
                     "ms_per_character_frame": 1000 * walls[1] / (b * (F - 1)),
                     "reset_frames": int(out.failed.sum()),
                     "mpjpe_mm": float(np.mean([tracking(t.model, t.body_ids, q, t.ref) for q in out.qpos])),
                     "wrench_max": float(max(out.wrench.force.max(), out.wrench.torque.max()))})
        print(rows[-1], flush=True)
    import jax
    res = {"run": run_record(args, argv, "bench_mpc.py"), "clip": name, "frames": F, "substeps": K,
           "mpc": vars(config), "device": str(jax.devices()[0]), "rows": rows}
    write_json(res, args.out)
    return res


if __name__ == "__main__":
    main()

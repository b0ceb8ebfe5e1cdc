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

from common import body_error_mm, run_record, write_json  # noqa: E402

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


def row(engine: str, batch: int, walls: list[float], frames: int, failed, qpos, t, wrench) -> dict:
    """One engine's row: wall seconds of its first and last call, ms per character-frame of the last, reset frames,
    MPJPE (mm) of the tracked bodies over the characters' ``qpos`` (b, F, nq), the external wrench's maximum."""
    import numpy as np
    return {"engine": engine, "batch": batch, "first_call_s": walls[0], "second_call_s": walls[-1],
            "ms_per_character_frame": 1000 * walls[-1] / (batch * (frames - 1)), "reset_frames": int(np.sum(failed)),
            "mpjpe_mm": float(np.mean([body_error_mm(t.model, q, t.body_ids, t.ref) for q in qpos])),
            "wrench_max": float(max(np.max(wrench.force, initial=0), np.max(wrench.torque, initial=0)))}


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
    rows.append(row("pd", 1, [time.perf_counter() - t0], F, failed, [q], t, wr))
    print(rows[-1], flush=True)
    if not args.no_c:
        t0 = time.perf_counter()
        q, _, failed, wr, _ = mpc.track_mpc(t.model, kp, t.target_qpos, t.ref, t.body_ids, t.geoms, fps, K, fail,
                                            config)
        rows.append(row("c", 1, [time.perf_counter() - t0], F, failed, [q], t, wr))
        print(rows[-1], flush=True)
    for b in args.batches:
        qs, refs = np.repeat(t.target_qpos[None], b, 0), np.repeat(t.ref[None], b, 0)
        walls = []
        for _ in range(2):                       # the first call compiles
            t0 = time.perf_counter()
            out = mpc_mjx.track(t.model, kp, qs, refs, t.body_ids, t.geoms, fps, K, fail, config)
            walls.append(time.perf_counter() - t0)
        rows.append(row("mjx", b, walls, F, out.failed, out.qpos, t, out.wrench))
        print(rows[-1], flush=True)
    import jax
    res = {"run": run_record(args, argv, "bench_mpc.py"), "clip": name, "frames": F, "substeps": K,
           "mpc": vars(config), "device": str(jax.devices()[0]), "rows": rows}
    write_json(res, args.out)
    return res


if __name__ == "__main__":
    main()

"""Character-steps/s of the dynamic module: MJX (jit + vmap + scan) vs C MuJoCo, plus compile time.

    .venv/bin/python experiments/bench_physics.py --batches 1 64 512 --frames 10 [--terrain bumps]

A character-step is one physics substep of one character; a frame is ``--substeps`` of them. MJX runs
``jit(vmap(scan(sim_step)))`` over ``--frames`` frames. C MuJoCo runs (a) ``CSim`` (same MJCF and PD; the PD
law is the JAX function, called once per substep, so this includes dispatch overhead) for one character and
(b) ``mujoco.rollout`` of the same model, uncontrolled, with 2 threads for each batch size (an upper bound), and
(c) the controllers' cost: the closed loop's sampling MPC (``pomp demo``'s default) beside the PD, per frame and
per physics step, one character holding its standing pose (``--mpc-frames``).
Uses the first Bandai clip as the character when the data is present, else a tiny built-in skeleton.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tarfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from pomp_jax.sim.character import build_character  # noqa: E402
from pomp_jax.sim.cmujoco import CSim, rollout_passive  # noqa: E402
from pomp_jax.sim.pd import PDConfig  # noqa: E402
from pomp_jax.sim.pose import Pose  # noqa: E402
from pomp_jax.sim.step import SimConfig, make_sim, sim_init, sim_step  # noqa: E402
from pomp_jax.sim.terrain import TerrainConfig, make_terrain  # noqa: E402


def load_character(data: Path):
    from sim_helpers import parse_bvh_text, tiny_skeleton
    arc = data / "bandai-namco" / "bandai-namco-1.tar.xz"
    if arc.exists():
        with tarfile.open(arc) as t:
            m = next(m for m in t if m.name.endswith(".bvh"))
            skel, R, _ = parse_bvh_text(t.extractfile(m).read().decode(), scale=0.01)
        return build_character(skel, ref_rotations=R[0]), R[0], "bandai22"
    skel = tiny_skeleton()
    return build_character(skel), np.tile([1.0, 0, 0, 0], (skel.num_joints, 1)), "tiny"


def controller_cost(sim, pose: Pose, frames: int, substeps: int, pd_ms: float) -> dict:
    """The closed loop's MPC (``realtime_mpc.CLOSED_LOOP_MPC`` in ``sim.mpc_runner.MPCRunner``, no root assist)
    holding the standing pose for ``frames`` frames, one character, C MuJoCo: ms per frame and per physics step,
    beside the PD's (``pd_ms`` per frame, ``CSim``)."""
    from pomp_jax.realtime_mpc import CLOSED_LOOP_FAIL_DISTANCE, CLOSED_LOOP_MPC, CLOSED_LOOP_RELATIVE
    from pomp_jax.sim.mpc_runner import MPCRunner
    from pomp_jax.sim.runner import CRunner

    mpc = MPCRunner(CRunner.from_sim(sim, 1), np.asarray(sim.kp), CLOSED_LOOP_MPC, "buffer",
                    CLOSED_LOOP_FAIL_DISTANCE, relative=CLOSED_LOOP_RELATIVE)
    target = Pose(np.asarray(pose.root_pos, np.float64)[None], np.asarray(pose.rotations, np.float64)[None])
    state = mpc.reset(target)
    mpc.future = np.tile(mpc.csim.data.qpos, (CLOSED_LOOP_MPC.horizon, 1))        # the standing pose, held
    mpc.step(state, target)
    t0 = time.perf_counter()
    for _ in range(frames):
        mpc.step(state, target)
    ms = 1e3 * (time.perf_counter() - t0) / frames
    return dict(batch=1, controller="mpc", samples=CLOSED_LOOP_MPC.samples, horizon=CLOSED_LOOP_MPC.horizon,
                mpc_ms_per_frame=round(ms, 2), mpc_ms_per_physics_step=round(ms / substeps, 3),
                pd_ms_per_frame=round(pd_ms, 3), pd_ms_per_physics_step=round(pd_ms / substeps, 4),
                mpc_over_pd=round(ms / pd_ms, 1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 512])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--substeps", type=int, default=8)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--cell", type=float, default=0.1, help="heightfield grid spacing, m")
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("POMP_DATA", ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", type=Path, default=None, help="write results as JSON here")
    ap.add_argument("--mpc-frames", type=int, default=5,
                    help="frames of the closed loop's MPC timed beside the PD (0: skip)")
    args = ap.parse_args(argv)

    ch, ref, name = load_character(args.data)
    terrain = None if args.terrain == "flat" else make_terrain(0, TerrainConfig(kind=args.terrain, cell=args.cell))
    cfg = SimConfig(fps=args.fps, substeps=args.substeps, pd=PDConfig(root_torque_limit=1000.0))
    sim = make_sim(ch, terrain, cfg)
    pose = jax.device_put(Pose(jnp.asarray(ch.ref_root_pos, jnp.float32), jnp.asarray(ref, jnp.float32)))
    mj = sim.meta.mj_model
    print(f"character {name}: nq {mj.nq} nv {mj.nv} geoms {mj.ngeom} terrain {args.terrain} "
          f"substeps {args.substeps} frames {args.frames} devices {jax.devices()}", flush=True)
    results = []

    def run(states, targets):
        def body(st, _):
            st, p, imp, _ = jax.vmap(sim_step, in_axes=(None, 0, 0))(sim, st, targets)
            return st, imp.sum()
        return jax.lax.scan(body, states, None, length=args.frames)

    run_j = jax.jit(run)
    for B in args.batches:
        targets = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), pose)
        states = jax.jit(jax.vmap(lambda p: sim_init(sim, p)))(targets)
        t0 = time.perf_counter()
        out = run_j(states, targets)
        jax.block_until_ready(out)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = run_j(out[0], targets)
        jax.block_until_ready(out)
        dt = time.perf_counter() - t0
        steps = B * args.frames * args.substeps
        qpos0 = np.tile(mj.qpos0, (B, 1))
        t1 = time.perf_counter()
        rollout_passive(mj, qpos0, args.frames * args.substeps, nthread=2)
        c_dt = time.perf_counter() - t1
        r = dict(batch=B, mjx_compile_plus_first_run_s=round(compile_s, 2), mjx_steps_per_s=round(steps / dt, 1),
                 mjx_frames_per_s=round(B * args.frames / dt, 2), c_rollout_passive_steps_per_s=round(steps / c_dt, 1))
        results.append(r)
        print(json.dumps(r), flush=True)

    c = CSim.of(sim)
    c.reset(pose)
    c.step(pose)
    t0 = time.perf_counter()
    for _ in range(args.frames):
        c.step(pose)
    dt = time.perf_counter() - t0
    pd_ms = 1e3 * dt / args.frames
    r = dict(batch=1, c_csim_pd_steps_per_s=round(args.frames * args.substeps / dt, 1))
    results.append(r)
    print(json.dumps(r), flush=True)
    if args.mpc_frames:
        results.append(controller_cost(sim, pose, args.mpc_frames, args.substeps, pd_ms))
        print(json.dumps(results[-1]), flush=True)
    if args.out:
        from pomp_jax.provenance import code_state
        rec = {"command": " ".join([".venv/bin/python", "experiments/bench_physics.py"]
                                   + list(sys.argv[1:] if argv is None else argv)),
               "date": time.strftime("%Y-%m-%d %H:%M:%S"), "code": code_state(),
               "load_average": list(os.getloadavg()), "rows": results}
        args.out.write_text(json.dumps(rec, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Fig. 3: ablation of the dynamic module (DM) and the phase encoding module (PEM) when an obstacle appears
in front of a walking character at frame 40.

The character walks straight ahead (+Z) at ``--speed`` with the dataset's walk label. The scene is a
heightfield that is flat for frames 0-39; from frame 40 a box (``--box-height`` x ``--box-depth`` x
``--box-width`` m) stands across the path ``--ahead`` metres in front of where the character is at frame 40
(the simulator's heightfield data and the kinematic terrain input are both swapped; same shapes, so the
compiled rollout is reused; segments of 40 frames). Variants: ``w/o DM`` (kinematic only), ``w/o PEM``
(dynamics, predicted phase fed back), ``POMP`` (both; needs the aligned PAE, DATASET/models/pae_aligned.npz).
Per variant: root forward position and height, foot penetration into the terrain after frame 40 (foot joints,
and the simulated character's foot colliders dressed on the pose: ``sim.clearance.foot_collider_clearance``), simulator
resets, whether the root got past the box, and the root speeds of the simulated and the target pose
(``fig4_pem_velocity.py`` plots those).

    .venv/bin/python experiments/fig3_ablation.py DATASET [--checkpoints pomp=P] [--pae P] [--frames 200]
        [--variants "w/o DM" "w/o PEM" POMP] [--out JSON] [--figure PNG]
    .venv/bin/python experiments/fig3_ablation.py --smoke      # kinematic variant only (no MJX compile)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from common import (add_common_arguments, add_real_arguments, dataset_and_checkpoints, output_paths,  # noqa: E402
                    run_record, smoke_setup, write_json)

NAME = "fig3"
SEGMENT = 40
VARIANTS = {"w/o DM": (False, False), "w/o PEM": (True, False), "POMP": (True, True)}   # (dynamics, PEM)


def obstacle_terrain(distance: float, height: float, depth: float, width: float, half: float = 8.0,
                     cell: float = 0.1):
    """(flat heightfield, heightfield with a box across +Z at ``distance`` m): sim.terrain.Terrain pair."""
    from pomp_jax.sim.terrain import Terrain

    n = int(round(2 * half / cell)) + 1
    g = np.linspace(-half, half, n)
    z, x = np.meshgrid(g, g, indexing="xy")            # columns: canonical z (MuJoCo x); rows: canonical x
    box = (z >= distance) & (z <= distance + depth) & (np.abs(x) <= width / 2)
    h1 = np.where(box, height, 0.0)
    return Terrain(np.zeros_like(h1), half, half, False), Terrain(h1, half, half, False)


def _swap(models, terrain, sim_hfield):
    """LoopModels on another heightfield of the same shape (no recompilation)."""
    sim = models.sim
    if sim is not None and sim_hfield is not None:
        sim = type(sim)(sim.model.replace(hfield_data=sim_hfield), sim.kp, sim.kd, sim.meta)
    return dataclasses.replace(models, terrain=terrain, sim=sim)


def run_variant(ckpt, ds, variant: str, args, pae_path=None) -> dict:
    """Roll out one variant (module doc); per-frame arrays as lists."""
    import jax
    import jax.numpy as jnp

    from pomp_jax import loop as L
    from pomp_jax.controls import joystick_controls
    from pomp_jax.eval.clips import foot_rest_heights
    from pomp_jax.eval.config import EvalConfig
    from pomp_jax.eval.generators import load_generator, rollout_setting
    from pomp_jax.eval.scoring import collider_penetration, foot_metrics, model_files
    from pomp_jax.motion.features import foot_joints

    dyn, pem = VARIANTS[variant]
    fps = float(ds.fps)
    frames = int(np.ceil((args.frames or 200) / SEGMENT) * SEGMENT)
    dist = args.speed * SEGMENT / fps + args.ahead
    t0, t1 = obstacle_terrain(dist, args.box_height, args.box_depth, args.box_width)
    cfg = EvalConfig(use_dynamics=dyn, use_phase_module=pem, substeps=args.substeps)
    names = ds.clip_names(args.split) or ds.clip_names()
    rest = foot_rest_heights(ds, names[:8])
    gen = load_generator(ckpt, ds, cfg, pae_path=pae_path, terrain=t1, foot_rest=rest)
    if variant == "POMP" and not gen.models.config.use_phase_module:
        return {"variant": variant, "skipped": "no aligned PAE (DATASET/models/pae_aligned.npz or --pae)"}
    pem = bool(gen.models.config.use_phase_module)            # "w/o DM" without a PAE runs without PEM too
    m1 = gen.models
    m0 = _swap(m1, t0, None if m1.sim is None else jnp.zeros_like(m1.sim.model.hfield_data))
    vocab = ds.vocab
    gait = next((i for i, c in enumerate(vocab.get("content", [])) if c == "walk"), 0 if vocab.get("content") else None)
    style = next((i for i, c in enumerate(vocab.get("style", [])) if c == "normal"), 0 if vocab.get("style") else None)
    c = joystick_controls([(frames / fps, 0.0, args.speed)], fps, gait=gait, n_gait=len(vocab.get("content", [])),
                          style=style, n_style=len(vocab.get("style", [])))
    s0 = L.init_state(m1, jax.random.PRNGKey(0))
    rest_yaw = float(s0.root_yaw)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), 1)
    state = L.batch_init(m0, keys, jnp.zeros((1, 2)), jnp.full((1,), -rest_yaw))
    outs = []
    if dyn and args.physics == "mujoco":
        # C MuJoCo host loop (pomp_jax.realtime): the box appears by writing its heightfield into the C model
        from pomp_jax.realtime import HostLoop

        host = HostLoop(m1, 1)
        mj = m1.sim.meta.mj_model
        box = mj.hfield_data.copy()
        mj.hfield_data[:] = 0.0
        host.models = m0
        state = host.init(keys, jnp.zeros((1, 2)), jnp.full((1,), -rest_yaw))
        for k in range(frames // SEGMENT):
            if k == 1:
                mj.hfield_data[:] = box
                host.models = m1
            seg = jax.tree_util.tree_map(lambda a: jnp.asarray(a[None, k * SEGMENT:(k + 1) * SEGMENT]), c)
            state, out = host.rollout(state, seg)
            outs.append((out.sim_positions, out.target_positions, out.failed, out.sim_pose.root_pos,
                         out.sim_pose.rotations))
        mj.hfield_data[:] = box
    for k in range(0 if outs else frames // SEGMENT):
        seg = jax.tree_util.tree_map(lambda a: jnp.asarray(a[None, k * SEGMENT:(k + 1) * SEGMENT]), c)
        state, out = L.batch_rollout_jit(m0 if k == 0 else m1, state, seg)
        outs.append(jax.tree_util.tree_map(np.asarray, (out.sim_positions, out.target_positions, out.failed,
                                                        out.sim_pose.root_pos, out.sim_pose.rotations)))
    sim = np.concatenate([o[0] for o in outs], axis=1)[0]
    tgt = np.concatenate([o[1] for o in outs], axis=1)[0]
    failed = np.concatenate([o[2] for o in outs], axis=1)[0]
    pose_root = np.concatenate([np.asarray(o[3]) for o in outs], axis=1)
    pose_rot = np.concatenate([np.asarray(o[4]) for o in outs], axis=1)
    root = m1.config.root
    speed = lambda p: np.concatenate([[0.0], np.linalg.norm(np.diff(p[:, root, [0, 2]], axis=0), axis=-1) * fps])
    sk = ds.skeleton()
    feet = foot_joints(sk)
    heel = np.array(["toe" not in sk.names[j].lower() for j in feet])
    after = np.zeros((1, frames), bool)
    after[0, SEGMENT:] = True
    fm = foot_metrics(sim[None], after, fps, feet, rest, heel, terrain=t1)
    fm.update(collider_penetration(m1, ds, pose_root, pose_rot, after, t1))
    return {"variant": variant, "rollout_setting": rollout_setting(gen, dataclasses.replace(cfg, seed=args.seed)),
            "model_files": model_files(gen), "dynamics": dyn, "phase_module": pem, "frames": frames,
            "obstacle_frame": SEGMENT,
            "obstacle_z": [dist, dist + args.box_depth], "box_height": args.box_height,
            "root_z": sim[:, root, 2].tolist(), "root_y": sim[:, root, 1].tolist(),
            "sim_speed": speed(sim).tolist(), "target_speed": speed(tgt).tolist(),
            "resets": int(failed.sum()), "crossed": bool(sim[-1, root, 2] > dist + args.box_depth),
            "penetration_after_40": fm["penetration"], "foot_skating_after_40": fm["foot_skating"],
            "collider_penetration_after_40": fm["collider_penetration"],
            "collider_depth_after_40_m": fm["collider_penetration_mean_depth_m"]}


def add_scenario_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--physics", choices=("mujoco", "mjx"), default="mujoco",
                    help="the dynamic module's runner: C MuJoCo host loop (default) or the all-MJX jitted loop")
    ap.add_argument("--pae", default=None, help="aligned-PAE model (default DATASET/models/pae_aligned.npz)")
    ap.add_argument("--speed", type=float, default=1.2, help="walking speed, m/s")
    ap.add_argument("--ahead", type=float, default=0.8, help="box distance ahead of the frame-40 position, m")
    ap.add_argument("--box-height", type=float, default=0.15)
    ap.add_argument("--box-depth", type=float, default=0.4)
    ap.add_argument("--box-width", type=float, default=2.0)
    ap.add_argument("--substeps", type=int, default=None, help="physics substeps (default: the dataset's simulate stage's)")


def figure(runs: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
    for r in runs:
        if "skipped" in r:
            continue
        ax[0].plot(r["root_z"], label=r["variant"])
        ax[1].plot(r["root_y"], label=r["variant"])
    for a in ax:
        a.axvline(SEGMENT, color="k", ls=":", lw=1)
    live = [r for r in runs if "skipped" not in r]
    if live:
        z0, z1 = live[0]["obstacle_z"]
        ax[0].axhspan(z0, z1, color="gray", alpha=0.3, label="box")
    ax[0].set_ylabel("root forward z (m)")
    ax[1].set_ylabel("root height (m)")
    ax[1].set_xlabel("frame")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_real_arguments(ap, fmd=False)
    add_common_arguments(ap, NAME)
    add_scenario_arguments(ap)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args(argv)
    if args.smoke:
        ds, paths, _ = smoke_setup(args, ("pomp",), encoder=False)
        args.variants = ["w/o DM"]
        args.frames = min(args.frames or 80, 80)
    else:
        ds, paths, _ = dataset_and_checkpoints(args, ("pomp",))
    out, fig = output_paths(args, NAME)
    runs = []
    for v in args.variants:
        r = run_variant(paths["pomp"], ds, v, args, args.pae)
        runs.append(r)
        print(f"{v}: " + (r["skipped"] if "skipped" in r else
                          f"crossed {r['crossed']}, resets {r['resets']}, penetration after frame 40 "
                          f"{r['penetration_after_40']:.1%}, collider "
                          + ("n/a" if r["collider_penetration_after_40"] is None
                             else f"{r['collider_penetration_after_40']:.1%}")), flush=True)
    res = {"experiment": NAME, **run_record(args, argv, "fig3_ablation.py"), "dataset": str(ds.path),
           "checkpoint": str(paths["pomp"]), "runs": runs, "figure": str(fig)}
    figure(runs, fig)
    write_json(res, out, echo=False)
    print(f"wrote {out} and {fig}")
    return res


if __name__ == "__main__":
    main()

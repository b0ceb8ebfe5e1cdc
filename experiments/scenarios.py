"""The behaviours of the paper's section 4.2 with a trained model: bump reactions, target tracking, terrain.

    .venv/bin/python experiments/scenarios.py bump    [--model DIR] [--impulses 0 50 100 200 400 800]
    .venv/bin/python experiments/scenarios.py target  [--model DIR]
    .venv/bin/python experiments/scenarios.py terrain [--model DIR] [--kinds flat bumps stairs boxes]
    .venv/bin/python experiments/scenarios.py all     [--model DIR]

Every scenario runs the closed loop with C MuJoCo physics (``pomp_jax.realtime.HostLoop``, what ``pomp demo``
runs), all its characters in one batch, and writes into ``--out`` (default ``experiments/results/scenarios``)
``<scenario>.json`` (numbers), ``<scenario>.png`` (plot) and ``<scenario>.gif`` / ``.mp4`` (video, unless
``--video none``). ``--smoke`` runs a few frames (tests).

- **bump**: characters walk straight; at ``--bump-time`` each gets a lateral push of one of ``--impulses`` N s
  on the pelvis over 0.1 s. Per impulse: whether it fell (root below ``outputs.FALL_FRACTION`` of its standing
  height), whether it stands at the end, the lowest root height; plot: root height over time.
- **target**: a hand is pulled (spring ``--stiffness`` N/m, at most ``--max-force`` N) toward a target circling
  in front of the chest while the character walks; a twin walks unpulled. Reports the hand-target distance with
  and without the pull, and how far the pulled character's root path departs from the twin's.
- **terrain**: the character walks the same straight path over each terrain kind (the paper's Fig. 3 case is
  ``boxes``: obstacles); foot penetration, falls, skating and distance travelled per kind.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pomp_jax.bundle import load_bundle  # noqa: E402
from pomp_jax.controls import stack_controls  # noqa: E402
from pomp_jax.demo import DEFAULT_MODEL, path_controls  # noqa: E402
from pomp_jax.outputs import FALL_FRACTION, rollout_metrics, world_positions, write_metrics_json  # noqa: E402
from pomp_jax.realtime import HostLoop  # noqa: E402
from pomp_jax.sim.perturb import Pull, impulse  # noqa: E402
from pomp_jax.sim.terrain import TerrainConfig, make_terrain  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "scenarios"


def _gait(bundle, layout, frames: int, word: str) -> tuple[np.ndarray, np.ndarray]:
    gait = np.zeros((frames, layout.n_gait), np.float32)
    i = bundle.label_index("content", word)
    if i is not None and i < layout.n_gait:
        gait[:, i] = 1.0
    style = np.zeros((frames, layout.n_style), np.float32)
    j = bundle.label_index("style", "normal")
    if j is not None and j < layout.n_style:
        style[:, j] = 1.0
    return gait, style


def straight_controls(bundle, models, b: int, frames: int, speed: float, spacing: float, word: str = "walk"):
    """B characters side by side (x = spacing * k), walking along +Z at ``speed`` m/s."""
    lay, fps = models.config.layout, models.config.fps
    gait, style = _gait(bundle, lay, frames, word)
    xs = (np.arange(b) - (b - 1) / 2.0) * spacing
    length = speed * frames / fps + 5.0
    ctrl = [path_controls(np.array([[x, 0.0], [x, length]]), np.full(frames, speed), fps, gait, style) for x in xs]
    return jax.tree_util.tree_map(jnp.asarray, stack_controls(ctrl)), np.stack([xs, np.zeros(b)], -1)


def run(models, controls, starts, pushes=None, pull=None, pull_update=None, seed: int = 0):
    """Host-loop rollout; ``pull_update(t, pull, state) -> pull`` changes the pull (target, on/off) each frame."""
    b = starts.shape[0]
    host = HostLoop(models, b)
    keys = jax.random.split(jax.random.PRNGKey(seed), b)
    state = host.init(keys, jnp.asarray(starts, jnp.float32), jnp.zeros(b), pushes=pushes, pull=pull)
    frames = controls.velocity.shape[1]
    outs = []
    t0 = time.perf_counter()
    for t in range(frames):
        if pull_update is not None:
            state = state._replace(pull=pull_update(t, state.pull, state))
        state, out = host.step(state, jax.tree_util.tree_map(lambda a: a[:, t], controls))
        outs.append(jax.device_get(out))
    seconds = time.perf_counter() - t0
    return jax.tree_util.tree_map(lambda *a: np.stack(a, 1), *outs), seconds, host


def standing_positions(models) -> np.ndarray:
    rest = models.rest_pose
    return world_positions(models.skeleton, models.config.root, np.asarray(rest.root_pos)[None],
                           np.asarray(rest.rotations)[None])[0]


def write_video(args, name: str, models, terrain, out, host) -> str | None:
    if args.video == "none":
        return None
    from pomp_jax.render import RenderScene, VideoConfig, mp4_available, render_frames
    from pomp_jax.render import write_video as wv
    from pomp_jax.sim.pose import poses_to_qpos_np

    pm = models.sim.meta.pose_map
    qpos = np.stack([poses_to_qpos_np(pm, out.sim_pose.root_pos[i], out.sim_pose.rotations[i])
                     for i in range(out.sim_positions.shape[0])])
    kind = args.video if args.video != "auto" else ("mp4" if mp4_available() else "gif")
    scene = RenderScene(out.sim_positions, tuple(models.skeleton.parents), models.config.fps,
                        root=models.config.root, qpos=qpos, mj_model=models.sim.meta.mj_model, terrain=terrain)
    frames, backend = render_frames(scene, VideoConfig(width=args.width, height=args.height, fps=args.video_fps,
                                                       distance=args.camera_distance))
    path = wv(args.out / f"{name}.{kind}", frames, args.video_fps)
    return f"{path.name} ({backend})"


# ------------------------------------------------------------------------------------------------ bump
def scenario_bump(args, bundle) -> dict:
    from dataclasses import replace as dc_replace

    if args.root_bound is not None:
        bundle = dc_replace(bundle, root_bound=args.root_bound)
    models = bundle.models(None, **({} if args.push_scale is None else {"push_residual_scale": args.push_scale}))
    cfg = models.config
    fps = cfg.fps
    imps = [float(v) for v in args.impulses]
    b = len(imps)
    controls, starts = straight_controls(bundle, models, b, args.frames, args.speed, args.spacing)
    frame = int(round(args.bump_time * fps))
    n = max(1, int(round(0.1 * fps)))
    body = models.sim.body_id(models.skeleton.names[cfg.root])
    pushes = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
        impulse(body, frame, np.array([v, 0.0, 0.0]), 1.0 / fps, frames=n) for v in imps])   # +x: sideways
    out, seconds, host = run(models, controls, starts, pushes=pushes, seed=args.seed)
    m = rollout_metrics(out.sim_positions, out.failed, models.skeleton, cfg.root, fps,
                        standing=standing_positions(models), seconds=seconds)
    stand_h = m["definitions"]["standing_root_height_m"]
    root_h = out.sim_positions[:, :, cfg.root, 1]
    tail = max(1, int(round(0.5 * fps)))
    rows = []
    for i, v in enumerate(imps):
        fell = bool(m["per_character"][i]["fell"])
        up_end = bool(np.all(root_h[i, -tail:] >= FALL_FRACTION * stand_h))
        rows.append({"impulse_ns": v, "fell": fell, "standing_at_end": up_end,
                     "outcome": "recovered" if not fell else ("got-up" if up_end else "fallen"),
                     "min_root_height_m": float(root_h[i].min()),
                     "lateral_displacement_m": float(out.sim_positions[i, -1, cfg.root, 0] - starts[i, 0])})
        print(f"[bump] {v:6.0f} N s: {rows[-1]['outcome']:9s} min root height {rows[-1]['min_root_height_m']:.2f} m",
              flush=True)
    res = {"impulses": rows, "root_bound": bundle.root_bound, "push_residual_scale": cfg.push_residual_scale,
           "push_recover_s": cfg.push_recover_s, "bump_frame": frame, "bump_seconds": n / fps, "body": models.skeleton.names[cfg.root],
           "walk_speed_mps": args.speed, "frames": args.frames, "fps": fps, "metrics": m}
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = np.arange(args.frames) / fps
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for i, v in enumerate(imps):
            ax.plot(t, root_h[i], label=f"{v:g} N s ({rows[i]['outcome']})")
        ax.axvline(frame / fps, color="k", ls=":", lw=1)
        ax.axhline(FALL_FRACTION * stand_h, color="r", ls="--", lw=1, label="fall threshold")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("root height (m)")
        ax.set_title("bump reactions of the trained model (closed loop, C MuJoCo)")
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(args.out / "bump.png", dpi=120)
        plt.close(fig)
    res["video"] = write_video(args, "bump", models, None, out, host)
    return res


# ---------------------------------------------------------------------------------------------- target
def scenario_target(args, bundle) -> dict:
    models = bundle.models(None)
    cfg = models.config
    fps = cfg.fps
    sk = models.skeleton
    from pomp_jax.motion.features import left_right_pairs, rotate_y

    hands = [r for l, r in left_right_pairs(sk.names) if "hand" in sk.names[r].lower()]
    if not hands:
        raise SystemExit(f"target: no left/right hand joints in the skeleton ({', '.join(sk.names)})")
    hand = hands[0]                                                   # the right hand
    controls, starts = straight_controls(bundle, models, 2, args.frames, args.speed, args.spacing)
    body = models.sim.body_id(sk.names[hand])
    on = np.array([[True], [False]])                                  # character 0 pulled, 1 its unpulled twin
    pull = Pull(jnp.array([[body], [body]], jnp.int32), jnp.zeros((2, 1, 3)),
                jnp.full((2, 1), args.stiffness), jnp.full((2, 1), args.max_force), jnp.zeros((2, 1), bool))
    active_from = int(round(args.bump_time * fps))
    targets = np.zeros((args.frames, 2, 3))

    def update(t, pl, state):
        # circling 0.25 m (0.5 Hz) around a point 0.45 m ahead of, 0.2 m to the right of and 1.3 m above the
        # character's current root frame
        pos, yaw = np.asarray(state.root_pos), np.asarray(state.root_yaw)
        ang = 2 * np.pi * 0.5 * t / fps
        local = np.stack([np.full(2, -0.2 + 0.25 * np.cos(ang)), np.full(2, 1.3) + 0.25 * np.sin(ang),
                          np.full(2, 0.45)], -1)                                       # root frame, (2, 3)
        tgt = rotate_y(local, yaw) + np.stack([pos[:, 0], np.zeros(2), pos[:, 1]], -1)
        targets[t] = tgt
        return pl._replace(target=jnp.asarray(tgt[:, None], jnp.float32), active=jnp.asarray(on & (t >= active_from)))

    out, seconds, host = run(models, controls, starts, pull=pull, pull_update=update, seed=args.seed)
    tg = targets.transpose(1, 0, 2)                                               # (2, F, 3)
    d = np.linalg.norm(out.sim_positions[:, :, hand] - tg, axis=-1)              # (2, F)
    sl = slice(min(active_from + int(round(0.5 * fps)), args.frames - 1), None)     # after 0.5 s of pulling
    root_dev = np.linalg.norm(out.sim_positions[0, :, cfg.root, [0, 2]].T - out.sim_positions[1, :, cfg.root, [0, 2]].T
                              - (starts[0] - starts[1]), axis=-1)
    res = {"hand": sk.names[hand], "stiffness_n_per_m": args.stiffness, "max_force_n": args.max_force,
           "pull_from_frame": active_from, "frames": args.frames, "fps": fps,
           "hand_target_distance_m": {"pulled_mean": float(d[0, sl].mean()), "unpulled_mean": float(d[1, sl].mean()),
                                      "pulled_median": float(np.median(d[0, sl])),
                                      "unpulled_median": float(np.median(d[1, sl]))},
           "root_path_departure_m": {"mean": float(root_dev[sl].mean()), "max": float(root_dev[sl].max())},
           "falls": int(sum(c["fell"] for c in rollout_metrics(out.sim_positions, out.failed, sk, cfg.root, fps,
                                                               standing=standing_positions(models))["per_character"]))}
    print(f"[target] hand-target distance: pulled {res['hand_target_distance_m']['pulled_mean']:.3f} m, unpulled "
          f"{res['hand_target_distance_m']['unpulled_mean']:.3f} m; root path departs {res['root_path_departure_m']['mean']:.3f} m "
          "on average from the unpulled twin's", flush=True)
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = np.arange(args.frames) / fps
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.3))
        ax[0].plot(t, d[0], label="pulled hand")
        ax[0].plot(t, d[1], label="unpulled twin")
        ax[0].axvline(active_from / fps, color="k", ls=":", lw=1)
        ax[0].set_xlabel("time (s)")
        ax[0].set_ylabel("hand to target (m)")
        ax[0].legend(fontsize=8)
        ax[1].plot(t, root_dev)
        ax[1].set_xlabel("time (s)")
        ax[1].set_ylabel("root path departure (m)")
        fig.suptitle("target tracking: a hand pulled toward a circling target while walking", fontsize=10)
        fig.tight_layout()
        fig.savefig(args.out / "target.png", dpi=120)
        plt.close(fig)
    res["video"] = write_video(args, "target", models, None, out, host)
    return res


# --------------------------------------------------------------------------------------------- terrain
def scenario_terrain(args, bundle) -> dict:
    rows = {}
    outs = {}
    for kind in args.kinds:
        ter = None if kind == "flat" else make_terrain(args.seed, TerrainConfig(kind=kind, half_extent=12.0,
                                                                                clear_radius=1.0))
        models = bundle.models(ter)
        cfg = models.config
        controls, starts = straight_controls(bundle, models, 1, args.frames, args.speed, args.spacing)
        out, seconds, host = run(models, controls, starts, seed=args.seed)
        m = rollout_metrics(out.sim_positions, out.failed, models.skeleton, cfg.root, cfg.fps,
                            standing=standing_positions(models), terrain=ter, seconds=seconds)
        rows[kind] = {k: m["mean"][k] for k in ("foot_skating_mps", "penetration_ratio", "penetration_max_depth_m",
                                                "distance_travelled_m", "min_root_height_m")}
        rows[kind]["falls"] = m["falls"]
        outs[kind] = (models, ter, out, host)
        print(f"[terrain] {kind:7s}: {rows[kind]['distance_travelled_m']:.1f} m, falls {m['falls']}, penetration "
              f"{100 * rows[kind]['penetration_ratio']:.1f} % of foot frames (max {rows[kind]['penetration_max_depth_m'] * 100:.1f} cm), "
              f"skating {rows[kind]['foot_skating_mps']:.3f} m/s", flush=True)
    res = {"kinds": rows, "frames": args.frames, "walk_speed_mps": args.speed}
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.3))
        for kind, (models, ter, out, _) in outs.items():
            r = models.config.root
            ax.plot(out.sim_positions[0, :, r, 2], out.sim_positions[0, :, r, 1], label=kind)
        ax.set_xlabel("distance along the path, z (m)")
        ax.set_ylabel("root height (m)")
        ax.legend(fontsize=8)
        ax.set_title("walking over generated terrains (closed loop, C MuJoCo)")
        fig.tight_layout()
        fig.savefig(args.out / "terrain.png", dpi=120)
        plt.close(fig)
    videos = {}
    for kind, (models, ter, out, host) in outs.items():
        videos[kind] = write_video(args, f"terrain_{kind}", models, ter, out, host)
    res["videos"] = videos
    return res


SCENARIOS = {"bump": scenario_bump, "target": scenario_target, "terrain": scenario_terrain}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", choices=(*SCENARIOS, "all"))
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--speed", type=float, default=1.2, help="walking speed, m/s")
    p.add_argument("--spacing", type=float, default=1.5, help="metres between characters side by side")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--impulses", type=float, nargs="*", default=[0, 50, 100, 200, 400, 800])
    p.add_argument("--bump-time", type=float, default=2.0, help="seconds before the push / the pull starts")
    p.add_argument("--root-bound", type=float, default=None,
                   help="bump: residual root force/torque bound in body weights (default: the model's own, 1.0 "
                        "for the shipped one); around each push the loop's push schedule scales it "
                        "(LoopConfig.push_residual_scale, 0.3)")
    p.add_argument("--push-scale", type=float, default=None,
                   help="bump: LoopConfig.push_residual_scale (default: the loop's, 0.3; 1.0 = no schedule)")
    p.add_argument("--stiffness", type=float, default=400.0)
    p.add_argument("--max-force", type=float, default=150.0)
    p.add_argument("--kinds", nargs="*", default=["flat", "bumps", "stairs", "boxes"])
    p.add_argument("--video", choices=("auto", "gif", "mp4", "none"), default="auto")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=270)
    p.add_argument("--video-fps", type=float, default=30.0)
    p.add_argument("--camera-distance", type=float, default=5.5)
    p.add_argument("--no-plot", dest="plot", action="store_false")
    p.add_argument("--smoke", action="store_true", help="a few frames, no video (tests)")
    args = p.parse_args(argv)
    if args.smoke:
        args.frames, args.video, args.bump_time = 8, "none", 2.0 / 60.0
        args.impulses = args.impulses[:2]
        args.kinds = args.kinds[:2]
    args.out.mkdir(parents=True, exist_ok=True)
    bundle = load_bundle(args.model)
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    for name in names:
        t0 = time.perf_counter()
        res = SCENARIOS[name](args, bundle)
        res.update({"scenario": name, "model": str(args.model), "model_source": bundle.source,
                    "seconds": time.perf_counter() - t0,
                    "command": "python experiments/scenarios.py " + " ".join(sys.argv[1:] if argv is None else argv)})
        path = write_metrics_json(args.out / f"{name}.json", res)
        print(f"[{name}] wrote {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``pomp demo``: argument parsing for ``demo.run_demo`` (a model folder -> a rollout along a path over terrain,
bumped -> BVH, video, metrics JSON)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pomp_jax.demo import CONTROLLERS, DEFAULT_MODEL, PHYSICS, VIDEO_KINDS, DemoOptions, default_compile_cache, run_demo
from pomp_jax.render import BACKENDS
from pomp_jax.sim.terrain import KINDS


def _waypoints(text: str) -> tuple[tuple[float, float], ...]:
    try:
        pts = tuple(tuple(float(v) for v in p.split(",")) for p in text.replace(" ", "").split(";") if p)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--path: expected 'x,z;x,z;...' in metres, got {text!r}") from None
    if len(pts) < 2 or any(len(p) != 2 for p in pts):
        raise argparse.ArgumentTypeError(f"--path: expected at least two 'x,z' waypoints, got {text!r}")
    return pts


def add_demo_arguments(p: argparse.ArgumentParser) -> None:

    d = DemoOptions()
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                   help="model folder (pomp_jax.bundle: kinematic.npz, pae_aligned.npz, skeleton.bvh, model.json); "
                        "default: the one shipped in pomp_jax/assets/default_model/")
    p.add_argument("--out", type=Path, default=d.out, help=f"output folder (default {d.out})")
    p.add_argument("--frames", type=int, default=d.frames, help=f"frames at the model's fps (default {d.frames})")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the terrain and the sampler")
    p.add_argument("--path", type=_waypoints, default=d.path,
                   help="waypoints 'x,z;x,z;...' in metres (canonical ground plane; default a 19.5 m loop)")
    p.add_argument("--terrain", choices=KINDS, default=d.terrain, help=f"generated terrain (default {d.terrain})")
    p.add_argument("--characters", type=int, default=d.characters, help="characters side by side (default 1)")
    p.add_argument("--walk-speed", type=float, default=d.walk_speed)
    p.add_argument("--run-speed", type=float, default=d.run_speed)
    p.add_argument("--run-from", type=float, default=d.run_from, help="fraction of the frames after which to run")
    p.add_argument("--style", default=d.style,
                   help=f"style label (a word of the model's style vocabulary; default {d.style!r}, ignored by a "
                        "model without styles)")
    p.add_argument("--action", default=None,
                   help="trigger a content of the model's vocabulary (e.g. a kick in a model trained on martial "
                        "arts) for --action-seconds from --action-frame, in place of the walk or run")
    p.add_argument("--action-frame", type=int, default=None, help="first frame of the action (default 20%% of the "
                                                                  "frames)")
    p.add_argument("--action-seconds", type=float, default=d.action_seconds)
    p.add_argument("--action-speed", type=float, default=d.action_speed,
                   help="m/s along the path during the action (default 0: in place)")
    p.add_argument("--bump-frame", type=int, default=None, help="frame of the push (default 35%% of the frames)")
    p.add_argument("--bump-impulse", type=float, default=d.bump_impulse,
                   help=f"lateral push on the root body, N s over 0.1 s (default {d.bump_impulse:g})")
    p.add_argument("--kinematic-only", action="store_true", help="ablation: no simulator (no push, no MJX compile)")
    p.add_argument("--phase-smoothing", type=float, default=None,
                   help="the loop's phase filter beta in [0, 1) (default: the loop's, 0.75; 0: the paper's "
                        "unfiltered phase encoding module)")
    p.add_argument("--physics", choices=PHYSICS, default=d.physics,
                   help="mujoco: C MuJoCo between the loop's jitted network stages (real time, compiles in "
                        "seconds; default); mjx: the whole loop as one jitted lax.scan with MJX (minutes to compile "
                        "on a CPU)")
    p.add_argument("--controller", choices=CONTROLLERS, default=d.controller,
                   help="mpc (default): no force on the character but its joint torques, the ground's contacts and "
                        "the push; the sampling MPC tracks the network's targets committed 0.4 s ahead (one "
                        "character, C MuJoCo, about 10 frames/s on a 2-core CPU; docs/physics.md); pd: the package PD "
                        "with the model's residual root force (an ablation: real time, several characters, MJX)")
    p.add_argument("--mpc-resync", type=float, default=d.mpc_resync, metavar="M",
                   help="--controller mpc: restart the network's committed chain from the simulated pose when its "
                        "joints are on average more than M metres from the committed target (0: never)")
    p.add_argument("--chunk", type=int, default=d.chunk, help="frames per compiled rollout call (--physics mjx)")
    p.add_argument("--video", choices=VIDEO_KINDS, default=d.video,
                   help="video file: mp4 (needs the video extra), gif, auto (mp4 if possible) or none")
    p.add_argument("--renderer", choices=BACKENDS, default=d.renderer,
                   help="mujoco (offscreen GL), matplotlib (skeleton view) or auto (mujoco if GL works)")
    p.add_argument("--width", type=int, default=d.width)
    p.add_argument("--height", type=int, default=d.height)
    p.add_argument("--video-fps", type=float, default=d.video_fps)
    p.add_argument("--compile-cache", type=Path, default=None,
                   help="folder of JAX's persistent compilation cache (default $JAX_COMPILATION_CACHE_DIR or "
                        "~/.cache/pomp-jax/jax): a rerun with the same model and sizes skips the compile")
    p.add_argument("--no-compile-cache", action="store_true", help="do not use a persistent compilation cache")
    p.add_argument("--stills", type=int, default=0, help="also write N evenly spaced video frames as still_<k>.png")


def options_from_args(args: argparse.Namespace) -> DemoOptions:
    return DemoOptions(model=args.model, out=args.out, frames=args.frames, seed=args.seed, path=tuple(args.path),
                       terrain=args.terrain, characters=args.characters, walk_speed=args.walk_speed,
                       run_speed=args.run_speed, run_from=args.run_from, style=args.style, bump_frame=args.bump_frame,
                       action=args.action, action_frame=args.action_frame, action_seconds=args.action_seconds,
                       action_speed=args.action_speed,
                       bump_impulse=args.bump_impulse, kinematic_only=args.kinematic_only, chunk=args.chunk,
                       physics=args.physics, controller=args.controller, mpc_resync=args.mpc_resync,
                       video=args.video, renderer=args.renderer, width=args.width, height=args.height,
                       video_fps=args.video_fps, stills=args.stills,
                       compile_cache=None if args.no_compile_cache else (args.compile_cache or default_compile_cache()),
                       loop_fields={} if args.phase_smoothing is None else {"phase_smoothing": args.phase_smoothing},
                       command=getattr(args, "command_line", None))


def cmd_demo(args: argparse.Namespace) -> int:
    run_demo(options_from_args(args))
    return 0

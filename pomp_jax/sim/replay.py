"""``pomp simulate DATASET``: replay every prepared clip through the simulator and store what it did.

Argument parsing only: the replay is ``sim.replayer.ClipReplayer`` (``--controller mpc``: ``sim.mpc``), the
dataset stage ``sim.dataset_sim.simulate_dataset``, the perturbed episodes (``--perturb``) ``sim.perturb_dataset``.
"""

from __future__ import annotations

import argparse
import math

from pomp_jax.errors import PompInputError
from pomp_jax.motion.shards import record_path, shard_argument
from pomp_jax.sim.dataset_sim import simulate_dataset
from pomp_jax.sim.perturb_dataset import perturb_dataset
from pomp_jax.sim.perturb_replay import load_perturb_config
from pomp_jax.sim.mpc import MPCConfig
from pomp_jax.sim.replayer import CONTROLLERS, ENGINES, SimulateConfig


def add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="prepared dataset folder (pomp prepare)")
    parser.add_argument("--limit", type=int, default=None, help="replay only the first N clips (sorted names)")
    parser.add_argument("--split", choices=("train", "val", "test"), default=None, help="only this split")
    parser.add_argument("--root-bound", type=float, default=SimulateConfig.root_bound,
                        help="residual root force/torque limit in body weights: an ablation assist, an external "
                             "force on the character (default %(default)s: none)")
    parser.add_argument("--substeps", type=int, default=SimulateConfig.substeps,
                        help="physics steps per animation frame (default %(default)s)")
    parser.add_argument("--retarget-steps", type=int, default=SimulateConfig.retarget_steps,
                        help="LM steps per frame of retargeting (0: use the mocap rotations as they are)")
    parser.add_argument("--fit-feet", action=argparse.BooleanOptionalAction, default=SimulateConfig.fit_feet,
                        help="refit each clip's foot collider boxes to its stance frames before tracking "
                             "(default on; docs/physics.md)")
    parser.add_argument("--controller", choices=CONTROLLERS, default=SimulateConfig.controller,
                        help="tracking controller: 'mpc' (sim/mpc.py: predictive-sampling MPC over the set points "
                             "of a compliant PD, which holds the character up with joint torques and contacts "
                             "alone; about 0.1-0.15 s a frame on one core, so hours for a full dataset: use "
                             "--workers or --shard) or 'pd' (the PD plus the residual root force of --root-bound; "
                             "datasets replayed before the MPC became the default resume with --controller pd "
                             "--root-bound 1 --no-fit-feet). Default %(default)s")
    parser.add_argument("--mpc", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override MPCConfig fields of --controller mpc, e.g. samples=16 horizon=12 seed=1")
    parser.add_argument("--engine", choices=ENGINES, default=SimulateConfig.engine,
                        help="the MPC's rollouts: 'c' (C MuJoCo, the fastest on a CPU) or 'mjx' (sim/mpc_mjx.py: "
                             "the same planner on MJX, jitted; meant for a GPU, minutes of compilation on a CPU). "
                             "Default %(default)s")
    parser.add_argument("--workers", type=int, default=1, help="processes replaying clips (default 1)")
    parser.add_argument("--perturb", metavar="CONFIG", default=None,
                        help="instead of the plain replay, run the perturbed episodes (bumps, pulls, falls, get-ups) "
                             "of this JSON config and add them as extra clips (see docs/physics.md)")
    parser.add_argument("--shard", type=shard_argument, default=None, metavar="K/N",
                        help="replay only shard K's share (K = 0..N-1) of the clips, recorded in DATASET/shards/; "
                             "run once more without --shard when every shard is done, to merge (docs/usage.md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_simulate(args: argparse.Namespace) -> int:
    if args.root_bound < 0 or not math.isfinite(args.root_bound):
        raise PompInputError(f"--root-bound must be >= 0, got {args.root_bound}", field="root_bound")
    if args.substeps < 1:
        raise PompInputError(f"--substeps must be >= 1, got {args.substeps}", field="substeps")
    cfg = simulate_config(args)
    if getattr(args, "perturb", None):
        return _simulate_perturbed(args, cfg)
    s = simulate_dataset(args.dataset, cfg, split=args.split, limit=args.limit, workers=max(1, args.workers),
                         progress=not args.no_progress, shard=args.shard)
    frames = sum(r.frames for r in s.results)
    fails = sum(r.failures for r in s.results)
    mp = sum(r.mpjpe_mm * r.frames for r in s.results) / max(frames, 1)
    secs = sum(r.seconds for r in s.results)
    print(f"simulated {s.written} clips ({frames} frames; {fails} failed frames; MPJPE {mp:.1f} mm; "
          f"{secs / max(frames, 1):.3f} s per frame, controller {cfg.controller}), "
          f"skipped {s.skipped}, errors {len(s.failed_clips)}")
    for n, e in s.failed_clips[:10]:
        print(f"  {n}: {e}")
    _report_shards(args, "simulate", s.merged_shards)
    return 0 if not s.failed_clips else 1


def simulate_config(args: argparse.Namespace) -> SimulateConfig:
    """The ``SimulateConfig`` of parsed ``add_simulate_arguments``."""
    return SimulateConfig(root_bound=args.root_bound, substeps=args.substeps,
                          retarget_steps=max(0, args.retarget_steps),
                          fit_feet=bool(getattr(args, "fit_feet", SimulateConfig.fit_feet)),
                          controller=getattr(args, "controller", SimulateConfig.controller),
                          mpc=mpc_config(getattr(args, "mpc", None) or []),
                          engine=getattr(args, "engine", SimulateConfig.engine))


def mpc_config(overrides) -> MPCConfig:
    """``MPCConfig`` with ``KEY=VALUE`` overrides (``--mpc``), each value parsed as its field's default's type."""
    kw = {}
    fields = MPCConfig.__dataclass_fields__
    for item in overrides:
        key, sep, value = str(item).partition("=")
        if not sep or key not in fields:
            raise PompInputError(f"--mpc expects KEY=VALUE with KEY one of {sorted(fields)}, got {item!r}",
                                 field="mpc")
        kind = type(getattr(MPCConfig(), key))
        try:
            kw[key] = kind(value)
        except ValueError:
            raise PompInputError(f"--mpc {key}: {value!r} is not a {kind.__name__}", field=f"mpc.{key}") from None
    return MPCConfig(**kw)


def _simulate_perturbed(args: argparse.Namespace, sim_cfg: SimulateConfig) -> int:
    """``--perturb CONFIG``: the perturbed episodes of that JSON config as extra clips."""
    cfg = load_perturb_config(args.perturb)
    s = perturb_dataset(args.dataset, cfg, sim_cfg, progress=not args.no_progress, shard=args.shard)
    print(f"perturbed episodes: {s.written} written, {s.skipped} skipped, errors {len(s.errors)}; "
          f"outcomes {s.outcomes}; frames by state {s.frames}")
    for n, e in s.errors[:10]:
        print(f"  {n}: {e}")
    _report_shards(args, "perturb", s.merged_shards)
    return 0 if not s.errors else 1


def _report_shards(args: argparse.Namespace, stage: str, merged: list) -> None:
    if args.shard is not None:
        print(f"shard {args.shard}: recorded in {record_path(args.dataset, stage, args.shard)}; when every "
              "shard is done, run this command once without --shard to merge")
    elif merged:
        print(f"merged {len(merged)} shard records into the manifest")

"""``pomp eval CHECKPOINT DATASET``: generate motion for a split's clip controls and measure it
(``eval.scoring.evaluate``; docs/metrics.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pomp_jax.eval.config import KINEMATIC_IMPULSES, KINEMATIC_PHASES, EvalConfig
from pomp_jax.eval.report import jsonable, result_table
from pomp_jax.eval.scoring import evaluate


def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="pomp train checkpoint (POMP, POMP-MoE or PFNN)")
    p.add_argument("dataset", help="prepared dataset folder the checkpoint was trained on")
    p.add_argument("--split", default="test")
    p.add_argument("--frames", type=int, default=None, help="frames per character (default: longest clip, <= 600)")
    p.add_argument("--characters", type=int, default=None, help="clips evaluated (default: the whole split)")
    p.add_argument("--dynamics", action="store_true", help="run the dynamic module (POMP)")
    p.add_argument("--physics", choices=("mujoco", "mjx"), default="mujoco",
                   help="with --dynamics: C MuJoCo between the jitted network stages (default; compiles in "
                        "seconds) or the all-MJX jitted loop (minutes of compile on a CPU)")
    p.add_argument("--controller", choices=("pd", "mpc"), default=EvalConfig.controller,
                   help="with --dynamics: the PD with the closed loop's residual root force (default) or the sampling "
                        "MPC at root bound 0 (pomp demo's default: no external force; one character after another, "
                        "about 10 frames/s each on a CPU)")
    p.add_argument("--no-phase-module", action="store_true", help="feed the predicted phase back (ablation)")
    p.add_argument("--phase-smoothing", type=float, default=None,
                   help="the loop's phase filter beta in [0, 1) (default: the loop's, 0.75; 0: the paper's "
                        "unfiltered phase encoding module)")
    p.add_argument("--window-mode", choices=("fade", "hold"), default=None,
                   help="the phase module's artificial frames: residual faded out (the loop's default) or held "
                        "(the paper's)")
    p.add_argument("--input-clip", type=float, default=EvalConfig.input_clip,
                   help="bound on the normalised inputs of every generator, in standard deviations (default "
                        "%(default)s)")
    p.add_argument("--no-input-clip", action="store_true", help="no bound on the normalised inputs")
    p.add_argument("--kinematic-impulses", choices=KINEMATIC_IMPULSES, default=EvalConfig.kinematic_impulses,
                   help="without a simulator, the impulse inputs of a checkpoint trained on the replay's: masked "
                        "(normalised to 0, the training mean; default) or zeros")
    p.add_argument("--kinematic-phase", choices=KINEMATIC_PHASES, default=EvalConfig.kinematic_phase,
                   help="without --dynamics, the phase a POMP rollout feeds back: its own predicted phase (default) "
                        "or the phase encoding module on its output")
    p.add_argument("--pae", default=None, help="aligned-PAE model (default DATASET/models/pae_aligned.npz)")
    p.add_argument("--fmd-encoder", default=None,
                   help="pomp fmd-encoder checkpoint (default DATASET/models/fmd_encoder.npz if present)")
    p.add_argument("--terrain", default="flat", help="flat | slope | stairs | bumps | boxes")
    p.add_argument("--terrain-seed", type=int, default=0)
    p.add_argument("--warmup", type=float, default=1.0, help="seconds excluded at the start (default 1)")
    p.add_argument("--repeats", type=int, default=1, help="timed rollouts for the runtime (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON file to write")


def cmd_eval(args: argparse.Namespace) -> int:
    cfg = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, use_dynamics=args.dynamics,
                     use_phase_module=not args.no_phase_module, seed=args.seed, warmup_s=args.warmup,
                     physics=args.physics, controller=args.controller, terrain=args.terrain,
                     terrain_seed=args.terrain_seed, repeats=args.repeats,
                     phase_smoothing=args.phase_smoothing, window_mode=args.window_mode,
                     input_clip=None if args.no_input_clip else args.input_clip,
                     kinematic_impulses=args.kinematic_impulses, kinematic_phase=args.kinematic_phase)
    enc = args.fmd_encoder
    if enc is None:
        cand = Path(args.dataset) / "models" / "fmd_encoder.npz"
        enc = cand if cand.exists() else None
    res = evaluate(args.checkpoint, args.dataset, cfg, fmd_encoder=enc, pae_path=args.pae)
    if enc is None:
        print("no FMD encoder (train one with `pomp fmd-encoder DATASET DATASET/models/fmd_encoder.npz` or "
              "pass --fmd-encoder): FMD not computed")
    print(result_table(res))
    print(f"compile + first rollout {res['compile_and_first_call_s']:.1f} s; {res['runtime_ms']:.2f} ms per frame "
          f"for {res['characters_per_call']} characters ({res['runtime_ms_per_character']:.3f} ms per character)")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(jsonable(res), indent=1))
        print(f"wrote {args.out}")
    return 0


__all__ = ["add_eval_arguments", "cmd_eval"]

"""``pomp pipeline SRC... OUT``: every stage from raw motion files to a trained model, in order.

prepare -> [prepare --onto OUT] -> [terrain --fit] -> [terrain --config] -> simulate -> [simulate --perturb] ->
train-pae -> train-pae --align -> phase -> train. Each stage is the ordinary sub-command (so a user can rerun any one of them by hand with the same flags),
and each skips what it has already done: ``prepare`` and ``simulate`` skip finished clips (``--perturb`` skips a
finished run of the same config), the trainers resume from their checkpoints (a finished one returns at once),
``phase`` skips clips written with the same model, ``terrain --config`` skips variants laid with the same config.
The bracketed stages run only when asked for (``--onto-sources``, ``--fit-terrain``: PFNN's patch fitting for
data captured on real terrain, ``--terrain-data CONFIG``: procedural terrains laid under the flat clips,
``--perturb``).
"""

from __future__ import annotations

import argparse
import time

from pomp_jax.provenance import code_state, record_run

ASSISTED_FLAGS = ("--controller", "pd", "--root-bound", "1", "--no-fit-feet")   # = sim.replayer.ASSISTED_PD (tested)
STAGES = ("prepare", "prepare-onto", "fit-terrain", "terrain-data", "simulate", "perturb", "train-pae", "align", "phase",
          "train")


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="+", help="sources (folders of .bvh files, .bvh or DeepMimic motion files, or "
                                          ".tar/.tar.xz archives of .bvh files); the last positional is OUT")
    p.add_argument("out", help="dataset folder; models go to OUT/models/")
    p.add_argument("--onto-sources", nargs="+", default=[], metavar="SRC",
                   help="sources on other skeletons (e.g. DeepMimic get-up clips), retargeted onto OUT's "
                        "skeleton after the main prepare (pomp prepare SRC... OUT --onto OUT)")
    p.add_argument("--fit-terrain", action="store_true",
                   help="fit PFNN's terrain patches to the clips (data captured on real terrain; pomp terrain OUT --fit)")
    p.add_argument("--terrain-data", metavar="CONFIG", default=None,
                   help="lay procedural terrains under the flat clips as extra clips before simulating "
                        "(pomp terrain OUT --config CONFIG, e.g. examples/terrain.json)")
    p.add_argument("--perturb", metavar="CONFIG", default=None,
                   help="also record perturbed episodes (pomp simulate OUT --perturb CONFIG, e.g. "
                        "examples/perturb.json)")
    p.add_argument("--config", choices=("small", "medium", "paper"), default="small",
                   help="model sizes (default small; medium: the kinematic module at 3/8 of the paper's widths, the "
                        "PAE at the paper's sizes)")
    p.add_argument("--pae-epochs", type=int, default=30, help="epochs of each PAE stage")
    p.add_argument("--pae-lr", type=float, default=1e-4, help="AdamW learning rate of the PAE stages (1e-4)")
    p.add_argument("--epochs", type=int, default=10, help="epochs of the kinematic module")
    p.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate of the kinematic module (1e-4)")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--perturbed-share", type=float, default=None,
                   help="share of training frames from perturbed episodes (default: all of them)")
    p.add_argument("--pae-stride", type=int, default=4, help="PAE windows centred on every N-th frame")
    p.add_argument("--workers", type=int, default=1, help="processes replaying clips in the simulate stages")
    p.add_argument("--replay", choices=("mpc", "pd"), default="mpc",
                   help="the simulate and perturb stages' controller: 'mpc' (pomp simulate's default: no external "
                        "force, about 0.1-0.15 s a frame on one core) or 'pd' (the assisted PD, --controller pd "
                        "--root-bound 1 --no-fit-feet: how the shipped model's data were replayed; minutes instead of "
                        "hours)")
    p.add_argument("--mirror", action="store_true", help="also prepare left/right mirrored copies of the clips")
    p.add_argument("--limit", type=int, default=None, help="only the first N source clips")
    p.add_argument("--fps-override", type=float, default=None, help="source frame rate, if the files are wrong")
    p.add_argument("--scale", default=None, help="metres per source unit, or 'auto'")
    p.add_argument("--seed", type=int, default=0, help="seed of the trainers")
    p.add_argument("--skip", nargs="*", default=[], choices=STAGES, help="stages not to run")
    p.add_argument("--no-progress", action="store_true")


def stage_commands(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """(stage, argv of the `pomp` sub-command) for every stage that applies, in order."""
    quiet = ["--no-progress"] if args.no_progress else []
    src = list(args.src) if isinstance(args.src, (list, tuple)) else [args.src]
    prep = ["prepare", *src, args.out, *quiet]
    if getattr(args, "mirror", False):
        prep += ["--mirror"]
    if args.limit is not None:
        prep += ["--limit", str(args.limit)]
    if args.fps_override is not None:
        prep += ["--fps-override", str(args.fps_override)]
    if args.scale is not None:
        prep += ["--scale", str(args.scale)]
    pae_config = "paper" if args.config == "medium" else args.config          # the PAE has no medium size
    pae = ["--config", pae_config, "--epochs", str(args.pae_epochs), "--batch-size", str(args.batch_size),
           "--stride", str(args.pae_stride), "--lr", str(args.pae_lr), "--seed", str(args.seed), *quiet]
    sim = ["simulate", args.out, "--workers", str(args.workers), *quiet]
    replay = list(ASSISTED_FLAGS) if getattr(args, "replay", "mpc") == "pd" else []
    train = ["train", args.out, "--config", args.config, "--epochs", str(args.epochs),
             "--batch-size", str(args.batch_size), "--lr", str(args.lr), "--seed", str(args.seed), *quiet]
    if args.perturbed_share is not None:
        train += ["--perturbed-share", str(args.perturbed_share)]
    cmds = [("prepare", prep)]
    if args.onto_sources:
        cmds.append(("prepare-onto", ["prepare", *args.onto_sources, args.out, "--onto", args.out, *quiet]
                     + (["--mirror"] if getattr(args, "mirror", False) else [])))   # the prepare stage's config
    if args.fit_terrain:
        cmds.append(("fit-terrain", ["terrain", args.out, "--fit", *quiet]))
    if args.terrain_data:
        cmds.append(("terrain-data", ["terrain", args.out, "--config", args.terrain_data, *quiet]))
    cmds.append(("simulate", [*sim, *replay]))
    if args.perturb:                   # the episodes with the replay's controller
        cmds.append(("perturb", [*sim, *replay, "--perturb", args.perturb]))
    cmds += [
        ("train-pae", ["train-pae", args.out, *pae]),
        ("align", ["train-pae", args.out, "--align", *pae]),
        ("phase", ["phase", args.out, *quiet]),
        ("train", train),
    ]
    return cmds


def cmd_pipeline(args: argparse.Namespace) -> int:
    """Run the stages through ``args.run_command`` (the ``pomp`` entry point's ``main``, set by cli.py)."""
    main = args.run_command
    run = {"command": getattr(args, "command_line", None), "code": code_state(),
           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "stages": {}}
    for stage, argv in stage_commands(args):
        if stage in args.skip:
            print(f"[pipeline] {stage}: skipped (--skip)")
            run["stages"][stage] = {"skipped": True}
            record_run(args.out, run)
            continue
        print(f"[pipeline] {stage}: pomp {' '.join(argv)}", flush=True)
        t0 = time.perf_counter()
        rc = main(argv)
        run["stages"][stage] = {"argv": ["pomp", *argv], "rc": int(rc), "seconds": round(time.perf_counter() - t0, 1)}
        record_run(args.out, run)
        if rc != 0:
            print(f"[pipeline] {stage} failed (exit {rc}); fix it and rerun: finished stages are skipped")
            return rc
        print(f"[pipeline] {stage}: done in {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"[pipeline] all stages done; dataset and models in {args.out}")
    return 0

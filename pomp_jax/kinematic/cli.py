"""``pomp train DATASET --config small|paper --model pomp|pomp-moe|pfnn`` (wired lazily by pomp_jax.cli);
``--coordinator/--num-processes/--process-id`` (or JAX's or SLURM's variables, ``pomp_jax.distributed``) join a
run of several processes."""

from __future__ import annotations

import argparse
from dataclasses import replace

from pomp_jax import distributed
from pomp_jax.errors import PompInputError
from pomp_jax.kinematic.data import PairsConfig
from pomp_jax.kinematic.train import PRESETS, TrainOptions, train_model


def _positive(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="prepared dataset folder (pomp prepare; pomp phase for the phase slots)")
    p.add_argument("--config", choices=PRESETS, default="small",
                   help="model size preset (default small; medium = the paper's structure at 3/8 of its widths, "
                        "about 3.9M parameters; paper = 22.45M-parameter POMP)")
    p.add_argument("--model", choices=("pomp", "pomp-moe", "pfnn"), default="pomp",
                   help="POMP (Ortho-MoE), POMP-MoE (standard MoE encoder) or the PFNN baseline")
    p.add_argument("--epochs", type=_positive, default=10)
    p.add_argument("--batch-size", type=_positive, default=1024, help="default 1024 (paper section 4.1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate (default 1e-4)")
    p.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW decoupled weight decay (1e-4)")
    p.add_argument("--dropout", type=float, default=0.3, help="drop rate (default 0.3)")
    p.add_argument("--out", default=None, help="checkpoint (default DATASET/models/<model>-<config>.npz); "
                                                "an existing one is resumed")
    p.add_argument("--no-phase", action="store_true",
                   help="train without the phase slots (zeros; ablations and smoke runs only; recorded)")
    p.add_argument("--pose-source", choices=("auto", "sim", "mocap"), default="auto",
                   help="x-side joint positions/velocities: simulated when present (auto), or forced")
    p.add_argument("--impulses", choices=("auto", "zeros"), default="auto",
                   help="contact-impulse inputs: the replay's when present (auto), or zeros (a model for rollouts "
                        "without a simulator, e.g. the kinematic-only rows; the evaluation then masks them)")
    p.add_argument("--pfnn-phase", choices=("auto", "pae", "contacts"), default="auto",
                   help="PFNN scalar phase: dominant PAE channel (default with phase slots) or foot contacts")
    p.add_argument("--trajectory-target", choices=("current", "next"), default="current",
                   help="y's future trajectory samples k = 1..L/2 from frame i's window (default) or frame i+1's")
    p.add_argument("--perturbed-share", type=float, default=None,
                   help="share of training frames from perturbed episodes (pomp simulate --perturb); default: all "
                        "of them (none with --impulses zeros: such a model cannot see what starts their falls), "
                        "0: none")
    p.add_argument("--max-clips", type=_positive, default=None,
                   help="use an evenly spread subset of this many training clips (CPU-sized runs)")
    p.add_argument("--max-val-clips", type=_positive, default=None, help="same for the validation split")
    p.add_argument("--gamma-frames", type=_positive, default=4096,
                   help="training frames for the Analytic-DPM Gamma re-estimate after training")
    p.add_argument("--diffusion-weight", type=float, default=None,
                   help="weight of the denoising (self-distillation) term of the loss (default 1; 0: the paper's "
                        "eq. 5 alone, an ablation)")
    p.add_argument("--ortho-form", choices=("cosine", "raw"), default=None,
                   help="orthogonality penalty: mean raw <w_i, w_j>^2 (default, the paper's) or mean cos^2 "
                        "(an ablation)")
    p.add_argument("--input-noise", type=float, default=None, metavar="STD",
                   help="Gaussian noise (std, normalised units) added in training to the x-side pose (root velocity, "
                        "joint positions and velocities) against the drift of rollouts fed their own output "
                        "(default 0, the paper's)")
    p.add_argument("--no-progress", action="store_true")
    g = p.add_argument_group("several processes (docs/usage.md); each unset one falls back to JAX_COORDINATOR_"
                             "ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID, then to SLURM's variables")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0's coordinator service, the same for every process")
    g.add_argument("--num-processes", type=_positive, default=None,
                   help="processes in the run (1: alone, whatever the environment says)")
    g.add_argument("--process-id", type=int, default=None, help="this process, 0..N-1 (0 writes the checkpoint)")


def options_from_args(args: argparse.Namespace) -> TrainOptions:
    """TrainOptions from the parsed arguments."""
    pairs = PairsConfig(use_phase=not args.no_phase, pose_source=args.pose_source,
                        trajectory_target=args.trajectory_target, pfnn_phase=args.pfnn_phase,
                        perturbed_share=args.perturbed_share, impulses=args.impulses)
    return TrainOptions(model=args.model, preset=args.config, epochs=args.epochs, batch_size=args.batch_size,
                        seed=args.seed, lr=args.lr, weight_decay=args.weight_decay, dropout=args.dropout,
                        pairs=pairs, max_clips=args.max_clips, max_val_clips=args.max_val_clips,
                        gamma_frames=args.gamma_frames, progress=not args.no_progress,
                        model_changes=loss_changes(args), command=getattr(args, "command_line", None))


def loss_changes(args: argparse.Namespace) -> tuple:
    """The model-config changes of ``--diffusion-weight`` / ``--ortho-form`` / ``--input-noise`` ((field, value),
    ...); they apply to the POMP models (PFNN has none of them)."""
    changes = tuple((k, v) for k, v in (("diffusion_weight", args.diffusion_weight),
                                        ("ortho_form", args.ortho_form),
                                        ("input_noise", args.input_noise)) if v is not None)
    if changes and args.model == "pfnn":
        raise PompInputError("--diffusion-weight / --ortho-form / --input-noise apply to pomp and pomp-moe, "
                             "not pfnn", field="model")
    return changes


def cmd_train(args: argparse.Namespace) -> int:
    cluster = distributed.resolve(args.coordinator, args.num_processes, args.process_id)
    distributed.initialize(cluster)
    opts = options_from_args(args)
    if cluster is not None and cluster.process_id != 0:          # process 0 alone reports
        train_model(args.dataset, args.out, replace(opts, progress=False), log=lambda line: None)
    else:
        train_model(args.dataset, args.out, opts)
    return 0

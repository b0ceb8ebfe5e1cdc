"""``pomp train-pae DATASET [--align]`` and ``pomp phase DATASET``: the phase stage of a prepared dataset.

Models live in the dataset folder unless ``--out`` says otherwise::

    DATASET/models/pae.npz            stage 1 (eq. 6), mocap velocities only
    DATASET/models/pae_aligned.npz    stage 2 (eq. 7, --align), needs the ``sim_velocities`` slot
    DATASET/models/*.train.npz        the training checkpoint beside each model (resume: run the command again)

Training: ``phase.train`` (``train_pae``, ``train_aligned``); ``--stride`` keeps every N-th centre frame.
``pomp phase``: ``phase.dataset_phase.write_phase_features`` writes ``phase_input`` / ``phase_output`` into
every clip file and records the stage in the manifest; a rerun skips the clips already written with the same
model hash.
"""

from __future__ import annotations

import argparse

from pomp_jax.phase.dataset_phase import write_phase_features
from pomp_jax.phase.train import PRESETS, PAETrainOptions, train_aligned, train_pae

# ------------------------------------------------------------------------------------------------------
# pomp train-pae


def add_train_pae_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="prepared dataset folder (pomp prepare)")
    p.add_argument("--align", action="store_true",
                   help="train the aligned-PAE (eq. 7) from the stage-1 model on sim_velocities (pomp simulate)")
    p.add_argument("--out", default=None, help="model file (default DATASET/models/pae.npz, or pae_aligned.npz "
                   "with --align); the checkpoint OUT.train.npz sits beside it, rerun to resume")
    p.add_argument("--stage1", default=None, help="with --align: stage-1 model (default DATASET/models/pae.npz)")
    p.add_argument("--config", choices=PRESETS, default="paper",
                   help="paper: whole-window kernels, DeepPhase sizes; small: 0.25 s kernels (CPU)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate (paper 1e-4)")
    p.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW weight decay (paper 1e-4)")
    p.add_argument("--stride", type=int, default=1, help="use windows centred on every N-th frame")
    p.add_argument("--amplitude-weight", type=float, default=1.0, help="with --align: w_a of eq. (7)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")


def cmd_train_pae(args: argparse.Namespace) -> int:
    """Stage 1 (eq. 6) on the train split, or with ``--align`` stage 2 (eq. 7); validation on the val split."""
    opts = PAETrainOptions(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                           weight_decay=args.weight_decay, stride=args.stride, seed=args.seed,
                           progress=not args.no_progress)
    if args.align:
        res = train_aligned(args.dataset, args.out, args.stage1, args.amplitude_weight, opts)
    else:
        res = train_pae(args.dataset, args.out, args.config, opts)
    last = res["history"][-1] if res["history"] else {}
    print(f"saved {res['out']}: {res['global_step']} steps, train loss {last.get('train_loss')}, "
          f"val loss {last.get('val_loss')}")
    return 0


# ------------------------------------------------------------------------------------------------------
# pomp phase


def add_phase_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="prepared dataset folder; phase_input / phase_output are written into its clips")
    p.add_argument("--model", default=None, help="PAE model file (default DATASET/models/pae_aligned.npz if it "
                   "exists, else DATASET/models/pae.npz)")
    p.add_argument("--key", default="velocities", help="velocity array to encode (velocities or sim_velocities)")
    p.add_argument("--mode", choices=("exact", "parameterised"), default="exact",
                   help="exact: each sample's phase from the window centred there; parameterised: from the "
                   "frame's own window (what the closed loop can do)")
    p.add_argument("--split", choices=("train", "val", "test"), default=None, help="only this split's clips")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--no-progress", action="store_true")


def cmd_phase(args: argparse.Namespace) -> int:
    """Phase variables of every frame of every clip (``window.clip_phase_features``), written into the clips."""
    res = write_phase_features(args.dataset, args.model, key=args.key, mode=args.mode, split=args.split,
                               batch_size=args.batch_size, progress=not args.no_progress)
    print(f"wrote phase_input / phase_output of {res['written']} clips, skipped {res['skipped']} already "
          f"written with this model; {res['done']} of {res['clips']} clips done")
    return 0


__all__ = ["add_train_pae_arguments", "cmd_train_pae", "add_phase_arguments", "cmd_phase"]

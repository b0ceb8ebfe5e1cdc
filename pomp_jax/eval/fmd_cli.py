"""``pomp fmd-encoder DATASET OUT``: train the motion encoder whose features FMD compares (``eval.fmd_train``)
on a prepared dataset's train split (content and style heads), report the validation accuracy, save it."""

from __future__ import annotations

import argparse

from pomp_jax.errors import DatasetError
from pomp_jax.eval.fmd_encoder import dataset_windows, save_encoder
from pomp_jax.eval.fmd_train import dataset_encoder_config, train_encoder
from pomp_jax.motion.canonical import body_joints
from pomp_jax.motion.prepared import PreparedDataset


def add_fmd_encoder_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``pomp fmd-encoder DATASET OUT``."""
    parser.add_argument("dataset", help="prepared dataset folder (pomp prepare)")
    parser.add_argument("out", help="checkpoint to write (.npz)")
    parser.add_argument("--seconds", type=float, default=1.0, help="window length in seconds (default 1)")
    parser.add_argument("--stride-seconds", type=float, default=0.25, help="window stride in seconds")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--weight-decay", type=float, default=1e-4)
    parser.add_argument("--embed-dim", type=int, default=128)
    parser.add_argument("--channels", type=int, nargs="+", default=[128, 128, 256],
                        help="conv widths (default 128 128 256)")
    parser.add_argument("--kernel", type=int, default=5, help="conv kernel in frames (odd)")
    parser.add_argument("--seed", type=int, default=0)


def cmd_fmd_encoder(args: argparse.Namespace) -> int:
    ds = PreparedDataset(args.dataset)
    sk = ds.skeleton()
    joints = tuple(body_joints(sk))
    left_out = [sk.names[j] for j in range(len(sk.names)) if j not in joints]
    if left_out:
        print(f"features of {len(joints)} body joints; left out (above the root-motion joint): {left_out}")
    x, y = dataset_windows(ds, "train", seconds=args.seconds, stride_seconds=args.stride_seconds, joints=joints)
    try:
        val = dataset_windows(ds, "val", seconds=args.seconds, stride_seconds=args.stride_seconds, joints=joints)
    except DatasetError:
        val = None
    cfg = dataset_encoder_config(ds, x, y, channels=tuple(args.channels), kernel=args.kernel,
                                 embed_dim=args.embed_dim, window_seconds=args.seconds, joints=joints)
    print(f"{len(x)} training windows of {x.shape[1]} frames x {x.shape[2]} features; heads {cfg.heads}")
    params, hist = train_encoder(x, y, cfg, epochs=args.epochs, batch_size=args.batch_size,
                                 learning_rate=args.lr, weight_decay=args.weight_decay, seed=args.seed,
                                 val=val, progress=True)
    save_encoder(args.out, params, cfg, {"dataset": str(args.dataset), "history": hist, "fps": ds.fps})
    last = hist[-1]
    print(f"saved {args.out}: loss {last['loss']:.4f}" +
          (f", val accuracy (content, style) {last['val_accuracy']}" if "val_accuracy" in last else ""))
    return 0


__all__ = ["add_fmd_encoder_arguments", "cmd_fmd_encoder"]

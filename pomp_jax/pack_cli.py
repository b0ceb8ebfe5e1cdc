"""``pomp pack DATASET OUT``: a model folder for ``pomp demo --model OUT`` from a ``pomp pipeline`` dataset
(``bundle.pack_model``; model.json written by code, ``model_card``)."""

from __future__ import annotations

import argparse
import json


def add_pack_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="a pomp pipeline output (DATASET/models/pomp-<config>.npz, pae_aligned.npz)")
    p.add_argument("out", help="model folder to write")
    p.add_argument("--config", default="small", help="which DATASET/models/pomp-<config>.npz (default small)")
    p.add_argument("--kinematic", default=None, help="another kinematic checkpoint")
    p.add_argument("--pae", default=None, help="another aligned-PAE")
    p.add_argument("--note", default="", help="a note for model.json's source record")
    p.add_argument("--license", default=None,
                   help="the data's licence, when its collections are not ones pomp knows (motion/licences.py)")


def cmd_pack(args: argparse.Namespace) -> int:
    from pomp_jax.bundle import pack_model

    extra = {"license": args.license} if args.license else None
    out = pack_model(args.dataset, args.out, config=args.config, kinematic=args.kinematic, pae=args.pae,
                     note=args.note, extra_source=extra)
    src = json.loads((out / "model.json").read_text())["source"]
    print(f"wrote {out}: {src['training']['model']}, licence: {src['license']}")
    return 0

"""Amplitude gap between simulated and mocap windows, before and after the aligned-PAE (POMP eq. 7).

    .venv/bin/python experiments/phase_align_gap.py DATASET [--stage1 DATASET/models/pae.npz]
        [--aligned DATASET/models/pae_aligned.npz] [--split test] [--stride 2] [--json OUT.json]

Needs the ``sim_velocities`` slot (``pomp simulate DATASET``) and both models (``pomp train-pae DATASET`` and
``pomp train-pae DATASET --align``). For every ``stride``-th frame of ``--split`` (frames flagged
``sim_failed`` dropped) it prints, per latent channel, mean |a(sim) - a^k(mocap)| with the stage-1 encoder on
the simulated window ("before": what the phase of a simulated character would be without alignment) and
with the aligned-PAE ("after"), a^k being the stage-1 amplitude of the mocap window of the same frame.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "experiments"))

from common import write_json  # noqa: E402

from pomp_jax.errors import DatasetError  # noqa: E402
from pomp_jax.motion.dataset import PreparedDataset  # noqa: E402
from pomp_jax.phase.data import dataset_source  # noqa: E402
from pomp_jax.phase.io import default_model_path  # noqa: E402
from pomp_jax.phase.evaluate import amplitude_gap  # noqa: E402
from pomp_jax.phase.io import load_model  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--stage1", default=None)
    ap.add_argument("--aligned", default=None)
    ap.add_argument("--split", default="test")
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ds = PreparedDataset(args.dataset)
    if not ds.has_arrays(["sim_velocities"]):
        raise DatasetError("no sim_velocities slot; run `pomp simulate DATASET` first", path=ds.path)
    s1_path = Path(args.stage1) if args.stage1 else default_model_path(ds.path, False)
    al_path = Path(args.aligned) if args.aligned else default_model_path(ds.path, True)
    stage1, cfg, stats, _ = load_model(s1_path)
    aligned, cfg2, _, _ = load_model(al_path)
    if cfg2 != cfg:
        raise DatasetError(f"stage-1 and aligned models have different configs ({cfg} vs {cfg2})", path=al_path)
    src = dataset_source(ds, cfg, stats, args.split, args.stride, {"sim": "sim_velocities", "mocap": "velocities"},
                         drop_failed=True)
    res = dict(amplitude_gap(stage1, aligned, cfg, src), split=args.split, stage1=str(s1_path),
               aligned=str(al_path))
    write_json(res, args.json)
    return res


if __name__ == "__main__":
    main()

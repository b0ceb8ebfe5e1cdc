"""``pomp train-pae DATASET [--align]`` and ``pomp phase DATASET``: the phase stage of a prepared dataset.

Models live in the dataset folder unless ``--out`` says otherwise::

    DATASET/models/pae.npz            stage 1 (eq. 6), mocap velocities only
    DATASET/models/pae_aligned.npz    stage 2 (eq. 7, --align), needs the ``sim_velocities`` slot
    DATASET/models/*.train.npz        the training checkpoint beside each model (resume: run the command again)

Training windows come from ``phase.data`` (cut per batch); ``--stride`` keeps every N-th centre frame.
Model files: ``phase.io``.

``pomp phase`` writes ``phase_input`` / ``phase_output`` (``features.LATER_SLOTS``) into every clip file and
records the stage (model file, its sha256, config, clips done) in the manifest; a rerun skips the clips
already written with the same model hash.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

import jax
from tqdm.auto import tqdm

from pomp_jax import checkpoint
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.prepared import PreparedDataset
from pomp_jax.optim import OptimConfig
from pomp_jax.phase.data import WindowSource, amplitude_targets, dataset_source, model_stats
from pomp_jax.phase.io import choose_model, default_model_path, load_model, save_model
from pomp_jax.phase.losses import init_aligned, make_align_loss, make_pae_loss
from pomp_jax.phase.pae import PAEConfig, pae_init
from pomp_jax.phase.window import clip_phase_features
from pomp_jax.training import TrainConfig, fit

# ------------------------------------------------------------------------------------------------------
# pomp train-pae


def add_train_pae_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="prepared dataset folder (pomp prepare)")
    p.add_argument("--align", action="store_true",
                   help="train the aligned-PAE (eq. 7) from the stage-1 model on sim_velocities (pomp simulate)")
    p.add_argument("--out", default=None, help="model file (default DATASET/models/pae.npz, or pae_aligned.npz "
                   "with --align); the checkpoint OUT.train.npz sits beside it, rerun to resume")
    p.add_argument("--stage1", default=None, help="with --align: stage-1 model (default DATASET/models/pae.npz)")
    p.add_argument("--config", choices=("paper", "small"), default="paper",
                   help="paper: whole-window kernels, DeepPhase sizes; small: 0.25 s kernels (CPU)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate (paper 1e-4)")
    p.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW weight decay (paper 1e-4)")
    p.add_argument("--stride", type=int, default=1, help="use windows centred on every N-th frame")
    p.add_argument("--amplitude-weight", type=float, default=1.0, help="with --align: w_a of eq. (7)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")


def _check_checkpoint(ckpt: Path, run: dict) -> None:
    """A checkpoint left by another run (config, stride, seed, data) must not be resumed silently."""
    if not ckpt.exists():
        return
    saved = checkpoint.load_meta(ckpt).get("run")
    if saved is not None and saved != run:
        diff = sorted(k for k in set(saved) | set(run) if saved.get(k) != run.get(k))
        raise PompInputError(f"a checkpoint of a different run is in the way (differs in {diff}); delete it "
                             "or pass another --out", path=ckpt)


def cmd_train_pae(args: argparse.Namespace) -> int:
    """Stage 1 (eq. 6) on the train split, or with ``--align`` stage 2 (eq. 7); validation on the val split."""
    ds = PreparedDataset(args.dataset)
    out = Path(args.out) if args.out else default_model_path(ds.path, args.align)
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt = out.with_suffix(".train.npz")
    tcfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, seed=args.seed,
                       optim=OptimConfig(lr=args.lr, weight_decay=args.weight_decay),
                       progress=not args.no_progress)
    run = {"aligned": bool(args.align), "stride": args.stride, "seed": args.seed, "batch_size": args.batch_size,
           "lr": args.lr, "weight_decay": args.weight_decay, "clips": len(ds.clip_names("train"))}
    has_val = bool(ds.clip_names("val"))

    if not args.align:
        cfg = PAEConfig.paper(ds.fps) if args.config == "paper" else PAEConfig.small(ds.fps)
        run["config"] = asdict(cfg)
        _check_checkpoint(ckpt, run)
        stats = model_stats(ds)
        train = dataset_source(ds, cfg, stats, "train", args.stride)
        val = dataset_source(ds, cfg, stats, "val", args.stride) if has_val else None
        params = pae_init(jax.random.PRNGKey(args.seed), cfg, train.padded["x"].shape[-1])
        loss_fn = make_pae_loss(cfg)
        meta = {"dataset": str(ds.path), "stage": "pae"}
        what = f"PAE ({args.config})"
    else:
        stage1_path = Path(args.stage1) if args.stage1 else default_model_path(ds.path, False)
        if not stage1_path.exists():
            raise DatasetError("no stage-1 PAE model; run `pomp train-pae DATASET` first", path=stage1_path)
        if not ds.has_arrays(["sim_velocities"]):
            raise DatasetError("the dataset has no simulated velocities (slot sim_velocities); run "
                               "`pomp simulate DATASET` first", path=ds.path)
        stage1, cfg, stats, _ = load_model(stage1_path)
        run.update(config=asdict(cfg), stage1_sha256=checkpoint.file_sha256(stage1_path),
                   amplitude_weight=args.amplitude_weight)
        _check_checkpoint(ckpt, run)
        keys = {"sim": "sim_velocities", "mocap": "velocities"}

        def paired(split: str) -> WindowSource:
            src = dataset_source(ds, cfg, stats, split, args.stride, keys, drop_failed=True)
            return src.select(["sim"], {"amp_target": amplitude_targets(stage1, cfg, src)})

        train = paired("train")
        val = paired("val") if has_val else None
        params = init_aligned(stage1)
        loss_fn = make_align_loss(cfg, None, args.amplitude_weight)
        meta = {"dataset": str(ds.path), "stage": "aligned", "stage1": str(stage1_path),
                "stage1_sha256": run["stage1_sha256"]}
        what = "aligned-PAE"
    print(f"{what}: {len(train)} training windows of ({cfg.num_frames}, {train.padded[train.keys[0]].shape[-1]})"
          + (f", {len(val)} validation" if val is not None else "") + f"; checkpoint {ckpt}")
    eval_fn = lambda p, b: loss_fn(p, b)[0]
    result = fit(loss_fn, params, train, tcfg, val_data=val, eval_fn=eval_fn if val is not None else None,
                 checkpoint_path=ckpt, meta=dict(meta, run=run))
    save_model(out, result.params, cfg, stats, dict(meta, history=result.history, run=run, epochs=args.epochs,
                                                    global_step=result.global_step, aligned=bool(args.align)))
    last = result.history[-1] if result.history else {}
    print(f"saved {out}: {result.global_step} steps, train loss {last.get('train_loss')}, "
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
    ds = PreparedDataset(args.dataset)
    path, aligned = choose_model(ds.path, args.model)
    params, cfg, stats, _ = load_model(path)
    if abs(cfg.fps - ds.fps) > 1e-6:
        raise DatasetError(f"model is for {cfg.fps} fps, the dataset is at {ds.fps}", path=path)
    sha = checkpoint.file_sha256(path)
    print(f"pomp phase: using the {'aligned-PAE' if aligned else 'stage-1 PAE'} model {path} (sha256 {sha[:12]})")
    prior = ds.manifest.get("stages", {}).get("phase") or {}
    same = (prior.get("model_sha256") == sha and prior.get("mode") == args.mode and prior.get("key") == args.key)
    done = set(prior.get("clips_done", [])) if same else set()
    names = ds.clip_names(args.split)
    info = {"model": str(path), "model_sha256": sha, "aligned": aligned, "pae_config": asdict(cfg),
            "mode": args.mode, "key": args.key, "slots": {}}
    todo = [n for n in names if n not in done]
    written = 0

    def record(complete: bool) -> None:
        all_names = ds.clip_names(None)
        ds.record_stage("phase", dict(info, clips_done=sorted(done), complete=complete and
                                      done >= set(all_names)))

    try:
        for n in tqdm(todo, desc="phase", unit="clip", disable=args.no_progress, dynamic_ncols=True):
            feats = clip_phase_features(params, cfg, stats, ds.clip(n, [args.key])[args.key], mode=args.mode,
                                        batch_size=args.batch_size)
            ds.write_arrays(n, feats)
            info["slots"] = {k: list(v.shape[1:]) for k, v in feats.items()}
            done.add(n)
            written += 1
            if written % 50 == 0:
                record(False)
    finally:
        if written or not same:
            if not info["slots"]:
                info["slots"] = prior.get("slots", {})
            record(True)
    print(f"wrote phase_input / phase_output of {written} clips, skipped {len(names) - len(todo)} already "
          f"written with this model; {len(done)} of {len(ds.clip_names(None))} clips done")
    return 0


__all__ = ["add_train_pae_arguments", "cmd_train_pae", "add_phase_arguments", "cmd_phase"]

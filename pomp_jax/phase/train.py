"""Train the PAE of a prepared dataset: stage 1 (eq. 6) on mocap velocities, or stage 2, the aligned-PAE
(eq. 7), on simulated velocities against the frozen stage-1 encoder's amplitudes.

Both train on the train split through ``training.fit`` (AdamW) and validate on the val split when it has clips.
The model is written by ``phase.io.save_model`` (default DATASET/models/pae.npz or pae_aligned.npz); the
training checkpoint OUT.train.npz sits beside it, and a rerun with the same run record (stage, stride, seed,
optimiser, data, config) resumes it; a checkpoint of another run is refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import jax

from pomp_jax import checkpoint
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.prepared import PreparedDataset
from pomp_jax.optim import OptimConfig
from pomp_jax.phase.data import WindowSource, aligned_source, dataset_source, model_stats
from pomp_jax.phase.io import default_model_path, load_model, save_model
from pomp_jax.phase.losses import init_aligned, make_align_loss, make_pae_loss
from pomp_jax.phase.pae import PAEConfig, Params, pae_init
from pomp_jax.training import TrainConfig, fit

__all__ = ["PRESETS", "PAETrainOptions", "checkpoint_path", "run_record", "check_checkpoint", "train_pae",
           "train_aligned"]

PRESETS = ("paper", "small")
Log = Callable[[str], None]


@dataclass(frozen=True)
class PAETrainOptions:
    """Optimisation of either stage: AdamW learning rate and weight decay (paper 1e-4 both); windows centred
    on every ``stride``-th frame."""

    epochs: int = 30
    batch_size: int = 1024
    lr: float = 1e-4
    weight_decay: float = 1e-4
    stride: int = 1
    seed: int = 0
    progress: bool = True


def checkpoint_path(out: Path) -> Path:
    """OUT.train.npz, the training checkpoint beside the model file OUT."""
    return out.with_suffix(".train.npz")


def run_record(ds: PreparedDataset, opts: PAETrainOptions, aligned: bool) -> dict:
    """What identifies a run (stored in the checkpoint and the model): stage, stride, seed, optimiser, the
    number of training clips; the caller adds the PAE config (and for stage 2 the stage-1 model's hash)."""
    return {"aligned": bool(aligned), "stride": opts.stride, "seed": opts.seed, "batch_size": opts.batch_size,
            "lr": opts.lr, "weight_decay": opts.weight_decay, "clips": len(ds.clip_names("train"))}


def check_checkpoint(ckpt: Path, run: dict) -> None:
    """A checkpoint left by another run (config, stride, seed, data) must not be resumed silently."""
    if not ckpt.exists():
        return
    saved = checkpoint.load_meta(ckpt).get("run")
    if saved is not None and saved != run:
        diff = sorted(k for k in set(saved) | set(run) if saved.get(k) != run.get(k))
        raise PompInputError(f"a checkpoint of a different run is in the way (differs in {diff}); delete it "
                             "or pass another --out", path=ckpt)


def _model_path(ds: PreparedDataset, out: str | Path | None, aligned: bool) -> Path:
    path = Path(out) if out else default_model_path(ds.path, aligned)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def train_pae(dataset: str | Path, out: str | Path | None = None, preset: str = "paper",
              opts: PAETrainOptions = PAETrainOptions(), log: Log = print) -> dict:
    """Stage 1 (eq. 6): a fresh PAE (``PAEConfig.paper`` or ``.small`` at the dataset's fps) on the train
    split's mocap velocity windows. Returns the summary of ``_fit_and_save``."""
    if preset not in PRESETS:
        raise PompInputError(f"config={preset!r}; expected one of {PRESETS}", field="config")
    ds = PreparedDataset(dataset)
    out = _model_path(ds, out, aligned=False)
    cfg = PAEConfig.paper(ds.fps) if preset == "paper" else PAEConfig.small(ds.fps)
    run = run_record(ds, opts, aligned=False)
    run["config"] = asdict(cfg)
    check_checkpoint(checkpoint_path(out), run)
    stats = model_stats(ds)
    train = dataset_source(ds, cfg, stats, "train", opts.stride)
    val = dataset_source(ds, cfg, stats, "val", opts.stride) if ds.clip_names("val") else None
    params = pae_init(jax.random.PRNGKey(opts.seed), cfg, train.padded["x"].shape[-1])
    meta = {"dataset": str(ds.path), "stage": "pae"}
    return _fit_and_save(out, f"PAE ({preset})", params, make_pae_loss(cfg), cfg, stats, train, val, opts, run,
                         meta, log)


def train_aligned(dataset: str | Path, out: str | Path | None = None, stage1: str | Path | None = None,
                  amplitude_weight: float = 1.0, opts: PAETrainOptions = PAETrainOptions(),
                  log: Log = print) -> dict:
    """Stage 2 (eq. 7): the aligned-PAE, initialised from the stage-1 model (default DATASET/models/pae.npz,
    left untouched), on the ``sim_velocities`` windows (frames flagged ``sim_failed`` dropped) with amplitude
    weight w_a. Returns the summary of ``_fit_and_save``."""
    ds = PreparedDataset(dataset)
    out = _model_path(ds, out, aligned=True)
    stage1_path = Path(stage1) if stage1 else default_model_path(ds.path, False)
    if not stage1_path.exists():
        raise DatasetError("no stage-1 PAE model; run `pomp train-pae DATASET` first", path=stage1_path)
    if not ds.has_arrays(["sim_velocities"]):
        raise DatasetError("the dataset has no simulated velocities (slot sim_velocities); run "
                           "`pomp simulate DATASET` first", path=ds.path)
    frozen, cfg, stats, _ = load_model(stage1_path)
    run = run_record(ds, opts, aligned=True)
    run.update(config=asdict(cfg), stage1_sha256=checkpoint.file_sha256(stage1_path),
               amplitude_weight=amplitude_weight)
    check_checkpoint(checkpoint_path(out), run)
    train = aligned_source(ds, frozen, cfg, stats, "train", opts.stride)
    val = aligned_source(ds, frozen, cfg, stats, "val", opts.stride) if ds.clip_names("val") else None
    meta = {"dataset": str(ds.path), "stage": "aligned", "stage1": str(stage1_path),
            "stage1_sha256": run["stage1_sha256"]}
    return _fit_and_save(out, "aligned-PAE", init_aligned(frozen), make_align_loss(cfg, None, amplitude_weight),
                         cfg, stats, train, val, opts, run, meta, log)


def _fit_and_save(out: Path, what: str, params: Params, loss_fn, cfg: PAEConfig, stats: dict,
                  train: WindowSource, val: WindowSource | None, opts: PAETrainOptions, run: dict, meta: dict,
                  log: Log) -> dict:
    """``training.fit`` with checkpoint ``checkpoint_path(out)``, then the model file ``out``.
    -> {"out", "checkpoint", "params", "cfg", "history", "global_step", "train_windows", "val_windows"}."""
    ckpt = checkpoint_path(out)
    log(f"{what}: {len(train)} training windows of ({cfg.num_frames}, {train.padded[train.keys[0]].shape[-1]})"
        + (f", {len(val)} validation" if val is not None else "") + f"; checkpoint {ckpt}")
    tcfg = TrainConfig(epochs=opts.epochs, batch_size=opts.batch_size, seed=opts.seed,
                       optim=OptimConfig(lr=opts.lr, weight_decay=opts.weight_decay), progress=opts.progress)
    eval_fn = (lambda p, b: loss_fn(p, b)[0]) if val is not None else None
    result = fit(loss_fn, params, train, tcfg, val_data=val, eval_fn=eval_fn, checkpoint_path=ckpt,
                 meta=dict(meta, run=run))
    save_model(out, result.params, cfg, stats, dict(meta, history=result.history, run=run, epochs=opts.epochs,
                                                    global_step=result.global_step, aligned=run["aligned"]))
    return {"out": out, "checkpoint": ckpt, "params": result.params, "cfg": cfg, "history": result.history,
            "global_step": result.global_step, "train_windows": len(train),
            "val_windows": 0 if val is None else len(val)}

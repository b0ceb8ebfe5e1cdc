"""Train the kinematic module (POMP, POMP-MoE) or the PFNN baseline on a prepared dataset.

``train_model(dataset, out, opts)``: training pairs (``data.build_pairs``), normalisation over the training
split, ``pomp_jax.training.fit`` (AdamW, cosine warm restarts 10 epochs x2, lr = wd = 1e-4, batch 1024,
dropout 0.3: paper section 4.1), then (POMP) a Monte-Carlo re-estimate of Analytic-DPM's Gamma on training
frames, stored in the same checkpoint. The checkpoint ``out`` (.npz) holds (params, optimiser state) and a
JSON meta with the model kind, preset, model config, layout, normalisation, the pair sources (phase, pose
source, impulses), step and history; ``kinematic.io.load_model`` reads it back for inference.

Resume: rerunning with the same arguments (or more --epochs) continues from ``out`` exactly (see
``training.fit``): the Gamma re-estimated after training is stored beside the training state, under the key
``inference/gamma``, so the training chain of a resumed run still sees the Gamma it was trained with, and a
1 + 1 epoch run equals a 2-epoch run.

Several processes (``pomp_jax.distributed``, initialised before this is called) train one model: every process
builds the pairs, each feeds its share of every global batch, process 0 alone writes ``out`` (training state,
then the Gamma), and every process returns once it is written.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import checkpoint, distributed
from pomp_jax.errors import PompInputError
from pomp_jax.kinematic import data as kdata
from pomp_jax.kinematic.config import KinematicConfig, PFNNConfig
from pomp_jax.kinematic.io import default_out, init_params, n_params, store_inference_gamma
from pomp_jax.kinematic.model import kinematic_estimate_gamma, make_eval_fn, make_loss_fn, trainable_mask
from pomp_jax.kinematic.pfnn import pfnn_apply, pfnn_loss
from pomp_jax.motion.layout import MotionLayout
from pomp_jax.motion.prepared import PreparedDataset
from pomp_jax.optim import OptimConfig
from pomp_jax.provenance import code_state
from pomp_jax.training import TrainConfig, fit

MODELS = ("pomp", "pomp-moe", "pfnn")
PRESETS = ("small", "medium", "paper")


@dataclass(frozen=True)
class TrainOptions:
    """What ``pomp train`` runs. max_clips / max_val_clips: evenly spread subsets (CPU-sized runs)."""

    model: str = "pomp"
    preset: str = "small"
    epochs: int = 10
    batch_size: int = 1024
    seed: int = 0
    lr: float = 1e-4
    weight_decay: float = 1e-4
    dropout: float = 0.3
    pairs: kdata.PairsConfig = kdata.PairsConfig()
    max_clips: int | None = None
    max_val_clips: int | None = None
    gamma_frames: int = 4096
    checkpoint_every_steps: int = 500
    progress: bool = True
    model_changes: tuple = ()           # ((field, value), ...) applied to the model config (tests, ablations)
    command: str | None = None          # the command line that asked for this run (recorded in the checkpoint)

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise PompInputError(f"model={self.model!r}; expected one of {MODELS}", field="model")
        if self.preset not in PRESETS:
            raise PompInputError(f"config={self.preset!r}; expected one of {PRESETS}", field="config")
        if self.epochs < 1 or self.batch_size < 1:
            raise PompInputError("epochs and batch_size must be >= 1", field="epochs")


def model_config(model: str, preset: str, layout: MotionLayout, dropout: float = 0.3, **changes
                 ) -> KinematicConfig | PFNNConfig:
    """The model config for a layout: POMP (Ortho-MoE), POMP-MoE (standard MoE) or PFNN, small or paper;
    ``changes`` override config fields."""
    if model == "pfnn":
        ctor = {"small": PFNNConfig.small, "medium": PFNNConfig.medium}.get(preset, PFNNConfig.paper)
        return ctor(d_x=layout.d_x, d_y=layout.d_y, dropout=dropout, **changes)
    kind = "ortho" if model == "pomp" else "moe"
    return KinematicConfig.from_layout(layout, preset, encoder_kind=kind, dropout=dropout, **changes)


def pfnn_eval_fn(cfg: PFNNConfig):
    """eval_fn(params, batch) -> MSE of PFNN's prediction (no dropout)."""
    def eval_fn(params, batch):
        return jnp.mean((pfnn_apply(params, cfg, batch["x"], batch["phase"]) - batch["y"]) ** 2)
    return eval_fn


def train_model(dataset: str | Path, out: str | Path | None = None, opts: TrainOptions = TrainOptions(),
                log=print) -> dict:
    """Train; returns {"params", "cfg", "history", "meta", "n_params", "out"}. See the module doc."""
    ds = PreparedDataset(dataset)
    out = default_out(dataset, opts.model, opts.preset) if out is None else Path(out)
    pcfg = opts.pairs
    if opts.model == "pfnn" and pcfg.pfnn_phase == "auto":
        pcfg = replace(pcfg, pfnn_phase="pae" if pcfg.use_phase else "contacts")
    t0 = time.perf_counter()
    train = kdata.build_pairs(ds, "train", pcfg, max_clips=opts.max_clips, progress=opts.progress)
    layout = train.layout
    val = None
    if ds.clip_names("val"):
        val = kdata.build_pairs(ds, "val", pcfg, layout=layout, max_clips=opts.max_val_clips,
                                progress=opts.progress)
    log(f"pairs: {len(train)} train, {0 if val is None else len(val)} val frames "
        f"(d_x {layout.d_x}, d_y {layout.d_y}) in {time.perf_counter() - t0:.1f} s; phase {train.meta['phase']}, "
        f"poses {train.meta['pose_source']}, impulses {train.meta['impulses']}, "
        f"PFNN phase {train.meta['pfnn_phase']}")
    if train.meta["phase"] == "zeros":
        log("WARNING: --no-phase: phase inputs/outputs are zeros (ablation / smoke run only)")

    norm = kdata.normalisation(train.x, train.y, pcfg.std_floor)
    if out.exists():                                    # resume: the stored statistics win
        saved = checkpoint.load_meta(out)
        for k in ("model", "preset"):
            if saved.get(k) != getattr(opts, k):
                raise PompInputError(f"checkpoint has {k}={saved.get(k)!r}, this run {getattr(opts, k)!r}; "
                                     "use another --out", path=out)
        if saved.get("layout") != asdict(layout):
            raise PompInputError(f"checkpoint layout {saved.get('layout')} differs from this dataset's "
                                 f"{asdict(layout)}", path=out)
        norm = kdata.norm_from_meta(saved["normalisation"])
    for p in (train, val):
        if p is not None:
            kdata.normalise(p.x, norm["x_mean"], norm["x_std"], inplace=True)
            kdata.normalise(p.y, norm["y_mean"], norm["y_std"], inplace=True)

    cfg = model_config(opts.model, opts.preset, layout, opts.dropout, **dict(opts.model_changes))
    params = init_params(opts.model, cfg, jax.random.PRNGKey(opts.seed))
    count = n_params(opts.model, params)
    log(f"model {opts.model} ({opts.preset}): {count:,} trainable parameters")

    keys = ("x", "y", "phase") if opts.model == "pfnn" else ("x", "y")
    train_arrays = {k: v for k, v in train.arrays().items() if k in keys}
    val_arrays = None if val is None else {k: v for k, v in val.arrays().items() if k in keys}
    if opts.model == "pfnn":
        loss_fn = lambda p, b, k: pfnn_loss(p, cfg, b, k)
        eval_fn, trainable = pfnn_eval_fn(cfg), None
    else:
        loss_fn, eval_fn, trainable = make_loss_fn(cfg), make_eval_fn(cfg), trainable_mask(params)
    meta = {"model": opts.model, "preset": opts.preset, "model_config": json.loads(json.dumps(asdict(cfg))),
            "layout": asdict(layout), "normalisation": kdata.norm_to_meta(norm), "pairs": train.meta,
            "val_pairs": None if val is None else val.meta, "dataset": str(Path(dataset).resolve()),
            "n_params": count, "max_clips": opts.max_clips, "max_val_clips": opts.max_val_clips,
            "command": opts.command, "code": code_state()}
    tcfg = TrainConfig(epochs=opts.epochs, batch_size=opts.batch_size, seed=opts.seed,
                       optim=OptimConfig(lr=opts.lr, weight_decay=opts.weight_decay),
                       checkpoint_every_steps=opts.checkpoint_every_steps, progress=opts.progress)
    res = fit(loss_fn, params, train_arrays, tcfg, val_data=val_arrays, eval_fn=eval_fn, checkpoint_path=out,
              meta=meta, trainable=trainable)
    for rec in res.history:
        log(f"epoch {rec['epoch']}: train loss {rec['train_loss']:.4f}, val loss "
            f"{rec['val_loss'] if rec['val_loss'] is None else round(rec['val_loss'], 4)}, {rec['seconds']:.0f} s")
    params = res.params
    saved = checkpoint.load_meta(out)
    if opts.model != "pfnn":
        n = min(opts.gamma_frames, len(train))
        idx = np.unique(np.linspace(0, len(train) - 1, n).round().astype(int))
        x = jnp.asarray(train.x[idx])
        a, b = cfg.gate_slice
        est = jax.jit(kinematic_estimate_gamma, static_argnames=("cfg", "step_counts", "with_estimates"))
        params, (points, raw) = est(params, cfg, x, x[:, a:b], jax.random.PRNGKey(opts.seed + 1),
                                    with_estimates=True)
        saved["gamma"] = {"estimated_on_train_frames": int(len(idx)), "points": np.asarray(points).tolist(),
                          "raw": [float(v) for v in np.asarray(raw)]}
        if distributed.is_writer():
            store_inference_gamma(out, params["state"]["gamma"], saved)
        distributed.barrier("train_model: Gamma stored")
        log(f"Analytic-DPM Gamma re-estimated on {len(idx)} training frames: "
            + ", ".join(f"n={int(p)}: {float(v):.3f}" for p, v in zip(np.asarray(points), np.asarray(raw))))
    log(f"saved {out} (step {res.global_step})")
    return {"params": params, "cfg": cfg, "history": res.history, "meta": saved, "n_params": count, "out": out}

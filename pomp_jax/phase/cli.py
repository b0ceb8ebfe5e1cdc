"""``pomp train-pae DATASET [--align]`` and ``pomp phase DATASET``: the phase stage of a prepared dataset.

Models live in the dataset folder unless ``--out`` says otherwise::

    DATASET/models/pae.npz            stage 1 (eq. 6), mocap velocities only
    DATASET/models/pae_aligned.npz    stage 2 (eq. 7, --align), needs the ``sim_velocities`` slot
    DATASET/models/*.train.npz        the training checkpoint beside each model (resume: run the command again)

Training windows are never materialised for the whole set (Bandai-2's 567k training frames would be ~18 GB of
121-frame windows): ``WindowSource`` keeps each clip's normalised velocities once, edge padded by H frames,
and cuts the windows of a batch on demand (``pomp_jax.training.BatchSource``). ``--stride`` keeps every N-th
centre frame.

``pomp phase`` writes ``phase_input`` / ``phase_output`` (``features.LATER_SLOTS``) into every clip file and
records the stage (model file, its sha256, config, clips done) in the manifest; a rerun skips the clips
already written with the same model hash.
"""

from __future__ import annotations

import argparse
import hashlib
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.phase.pae import PAEConfig, Params
from pomp_jax.phase.window import STD_FLOOR
from pomp_jax.training import BatchSource

MODEL_DIR = "models"
STAGE1_FILE = "pae.npz"
ALIGNED_FILE = "pae_aligned.npz"


# ------------------------------------------------------------------------------------------------------
# Windows cut per batch


class WindowSource(BatchSource):
    """Velocity windows centred on chosen frames of many clips, built per batch.

    arrays: {batch key: [per-clip (F_c, D) float arrays]} (already normalised); every key must have the same
    clips and frame counts. centres: per-clip int arrays of the centre frames to use. half: H, frames on
    each side (T = 2H + 1). extra: {batch key: (N, ...) array} of per-sample values (e.g. amplitude targets),
    N = total number of centres, in clip order. Each clip is edge padded on its own (its first / last frame
    repeated H times, as ``window.velocity_windows``), so windows never cross clips.
    Memory: the padded arrays, (sum F_c + 2 H n_clips) x D floats per key.
    """

    def __init__(self, arrays: dict[str, Sequence[np.ndarray]], centres: Sequence[np.ndarray], half: int,
                 extra: dict[str, np.ndarray] | None = None) -> None:
        if not arrays:
            raise PompInputError("no arrays given", field="arrays")
        n_clips = len(centres)
        self.half = int(half)
        self.padded: dict[str, np.ndarray] = {}
        lengths = None
        for key, clips in arrays.items():
            if len(clips) != n_clips:
                raise PompInputError(f"{key}: {len(clips)} clips, centres for {n_clips}", field=key)
            ls = [len(c) for c in clips]
            if lengths is None:
                lengths = ls
            elif ls != lengths:
                raise PompInputError(f"{key}: clip frame counts differ from the other keys'", field=key)
            h = self.half
            self.padded[key] = np.concatenate(
                [np.concatenate([np.repeat(c[:1], h, 0), c, np.repeat(c[-1:], h, 0)]).astype(np.float32)
                 for c in clips]) if clips else np.zeros((0, 1), np.float32)
        lengths = lengths or []
        starts = np.cumsum([0] + [n + 2 * self.half for n in lengths])[:-1]
        for i, (c, n) in enumerate(zip(centres, lengths)):
            if len(c) and (np.min(c) < 0 or np.max(c) >= n):
                raise PompInputError(f"clip {i}: centre frames outside [0, {n})", field="centres")
        self.clip_id = np.concatenate([np.full(len(c), i, np.int32) for i, c in enumerate(centres)]
                                      ) if n_clips else np.zeros(0, np.int32)
        self.frame = np.concatenate([np.asarray(c, np.int64) for c in centres]) if n_clips else np.zeros(0, int)
        # padded row of frame f of clip i is starts[i] + H + f, so its window starts at starts[i] + f
        self._start = (starts[self.clip_id] + self.frame).astype(np.int64) if n_clips else np.zeros(0, np.int64)
        self._offsets = np.arange(2 * self.half + 1)
        self.extra = dict(extra or {})
        for k, v in self.extra.items():
            if len(v) != len(self._start):
                raise PompInputError(f"extra {k!r} has {len(v)} rows for {len(self._start)} windows", field=k)
        self.keys = list(self.padded)

    def __len__(self) -> int:
        return len(self._start)

    @property
    def num_frames(self) -> int:
        return 2 * self.half + 1

    def take(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """{key: (B, T, D)} windows centred on samples ``indices``, plus the ``extra`` rows."""
        idx = np.asarray(indices)
        rows = self._start[idx][:, None] + self._offsets[None, :]
        out = {k: self.padded[k][rows] for k in self.keys}
        out.update({k: np.asarray(v)[idx] for k, v in self.extra.items()})
        return out

    def select(self, keys: Sequence[str], extra: dict[str, np.ndarray] | None = None) -> "WindowSource":
        """A view with only ``keys`` (shared arrays, no copy) and new ``extra`` rows."""
        view = object.__new__(WindowSource)
        view.__dict__.update(self.__dict__)
        view.padded = {k: self.padded[k] for k in keys}
        view.keys = list(keys)
        view.extra = dict(extra or {})
        return view

    def batches(self, batch_size: int):
        """Every window in order, in chunks: yields (indices, batch dict)."""
        for s in range(0, len(self), batch_size):
            idx = np.arange(s, min(s + batch_size, len(self)))
            yield idx, self.take(idx)


def model_stats(ds) -> dict[str, np.ndarray]:
    """Velocity normalisation {mean, std} (3J,) over the training split, from the dataset's stats.npz
    (the same numbers ``window.velocity_stats`` computes; std floored at 1e-5)."""
    mean, std = ds.stats()["velocities"]
    return {"mean": np.asarray(mean, np.float32), "std": np.maximum(np.asarray(std, np.float32), STD_FLOOR)}


def _flat(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, np.float32)
    return v.reshape(v.shape[0], -1)


def dataset_source(ds, cfg: PAEConfig, stats: dict, split: str | None, stride: int = 1,
                   keys: dict[str, str] | None = None, drop_failed: bool = False) -> WindowSource:
    """A ``WindowSource`` over the clips of ``split``: batch key -> dataset array (default {"x": "velocities"}),
    normalised with ``stats``, centres every ``stride``-th frame; ``drop_failed`` drops frames flagged in
    the optional ``sim_failed`` slot."""
    if stride < 1:
        raise PompInputError(f"stride must be >= 1, got {stride}", field="stride")
    if abs(float(ds.fps) - cfg.fps) > 1e-6:
        raise DatasetError(f"dataset is at {ds.fps} fps, the PAE config at {cfg.fps}", path=ds.path)
    keys = keys or {"x": "velocities"}
    names = ds.clip_names(split)
    if not names:
        raise DatasetError(f"no clips in split {split!r}", path=ds.path)
    arrays: dict[str, list] = {k: [] for k in keys}
    centres = []
    for n in names:
        c = ds.clip(n, list(keys.values()))
        for bk, dk in keys.items():
            arrays[bk].append((_flat(c[dk]) - stats["mean"]) / stats["std"])
        frames = np.arange(0, len(arrays[next(iter(keys))][-1]), stride)
        if drop_failed:
            try:
                failed = np.asarray(ds.clip(n, ["sim_failed"])["sim_failed"], bool)
                frames = frames[~failed[frames]]
            except DatasetError:          # the flag is optional
                pass
        centres.append(frames)
    src = WindowSource(arrays, centres, cfg.half_frames)
    if len(src) == 0:
        raise DatasetError(f"no usable frames in split {split!r}", path=ds.path)
    return src


def amplitude_targets(params: Params, cfg: PAEConfig, src: WindowSource, key: str = "mocap",
                      batch_size: int = 1024) -> np.ndarray:
    """a^k (N, C): the frozen stage-1 encoder's amplitudes on every ``key`` window of ``src``, in chunks."""
    from pomp_jax.phase.losses import mocap_amplitudes

    return np.concatenate([mocap_amplitudes(params, cfg, b[key], batch_size) for _, b in src.batches(batch_size)])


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


def default_model_path(dataset: str | Path, aligned: bool) -> Path:
    return Path(dataset) / MODEL_DIR / (ALIGNED_FILE if aligned else STAGE1_FILE)


def _check_checkpoint(ckpt: Path, run: dict) -> None:
    """A checkpoint left by another run (config, stride, seed, data) must not be resumed silently."""
    if not ckpt.exists():
        return
    from pomp_jax import checkpoint

    saved = checkpoint.load_meta(ckpt).get("run")
    if saved is not None and saved != run:
        diff = sorted(k for k in set(saved) | set(run) if saved.get(k) != run.get(k))
        raise PompInputError(f"a checkpoint of a different run is in the way (differs in {diff}); delete it "
                             "or pass another --out", path=ckpt)


def cmd_train_pae(args: argparse.Namespace) -> int:
    """Stage 1 (eq. 6) on the train split, or with ``--align`` stage 2 (eq. 7); validation on the val split."""
    from pomp_jax.motion.dataset import PreparedDataset
    from pomp_jax.optim import OptimConfig
    from pomp_jax.phase.losses import init_aligned, load_model, make_align_loss, make_pae_loss, save_model
    from pomp_jax.phase.pae import pae_init
    from pomp_jax.training import TrainConfig, fit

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
        run.update(config=asdict(cfg), stage1_sha256=file_sha256(stage1_path),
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


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def choose_model(dataset: str | Path, model: str | Path | None = None) -> tuple[Path, bool]:
    """(model path, is_aligned): ``model`` if given, else the aligned model if it exists, else stage 1."""
    if model is not None:
        p = Path(model)
        if not p.exists():
            raise PompInputError("model file not found", path=p)
        from pomp_jax import checkpoint
        return p, bool(checkpoint.load_meta(p).get("aligned", False))
    for aligned in (True, False):
        p = default_model_path(dataset, aligned)
        if p.exists():
            return p, aligned
    raise DatasetError("no PAE model in the dataset; run `pomp train-pae DATASET` first",
                       path=Path(dataset) / MODEL_DIR)


def cmd_phase(args: argparse.Namespace) -> int:
    """Phase variables of every frame of every clip (``window.clip_phase_features``), written into the clips."""
    from tqdm.auto import tqdm

    from pomp_jax.motion.dataset import PreparedDataset
    from pomp_jax.phase.losses import load_model
    from pomp_jax.phase.window import clip_phase_features

    ds = PreparedDataset(args.dataset)
    path, aligned = choose_model(ds.path, args.model)
    params, cfg, stats, _ = load_model(path)
    if abs(cfg.fps - ds.fps) > 1e-6:
        raise DatasetError(f"model is for {cfg.fps} fps, the dataset is at {ds.fps}", path=path)
    sha = file_sha256(path)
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


__all__ = ["WindowSource", "dataset_source", "model_stats", "amplitude_targets", "add_train_pae_arguments",
           "cmd_train_pae", "add_phase_arguments", "cmd_phase", "choose_model", "default_model_path",
           "file_sha256"]

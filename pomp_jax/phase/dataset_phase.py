"""Phase variables of a prepared dataset: ``phase_input`` / ``phase_output`` (``features.LATER_SLOTS``) of
every frame of every clip, from a PAE model (``window.clip_phase_features``), written into the clip files.

The manifest's ``phase`` stage records the model file, its sha256, the PAE config, the mode, the velocity key,
the slot shapes and the clips done (every ``RECORD_EVERY`` clips and at the end, also on an interruption); a
rerun with the same model hash, mode and key skips the clips already written.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from tqdm.auto import tqdm

from pomp_jax import checkpoint
from pomp_jax.errors import DatasetError
from pomp_jax.motion.prepared import PreparedDataset
from pomp_jax.phase.io import choose_model, load_model
from pomp_jax.phase.window import clip_phase_features

__all__ = ["RECORD_EVERY", "write_phase_features"]

RECORD_EVERY = 50          # clips between manifest updates


def write_phase_features(dataset: str | Path, model: str | Path | None = None, key: str = "velocities",
                         mode: str = "exact", split: str | None = None, batch_size: int = 1024,
                         progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Encode the ``key`` velocities (``velocities`` or ``sim_velocities``) of the clips of ``split`` (all when
    None) with ``model`` (default ``phase.io.choose_model``: the aligned model if it exists, else stage 1).
    mode "exact": each sample's phase from the window centred there; "parameterised": from the frame's own
    window. -> {"model", "aligned", "model_sha256", "written", "skipped", "done", "clips"} (clip counts;
    done and clips over the whole dataset)."""
    ds = PreparedDataset(dataset)
    path, aligned = choose_model(ds.path, model)
    params, cfg, stats, _ = load_model(path)
    if abs(cfg.fps - ds.fps) > 1e-6:
        raise DatasetError(f"model is for {cfg.fps} fps, the dataset is at {ds.fps}", path=path)
    sha = checkpoint.file_sha256(path)
    log(f"pomp phase: using the {'aligned-PAE' if aligned else 'stage-1 PAE'} model {path} (sha256 {sha[:12]})")
    prior = ds.manifest.get("stages", {}).get("phase") or {}
    same = (prior.get("model_sha256") == sha and prior.get("mode") == mode and prior.get("key") == key)
    done = set(prior.get("clips_done", [])) if same else set()
    names = ds.clip_names(split)
    info = {"model": str(path), "model_sha256": sha, "aligned": aligned, "pae_config": asdict(cfg),
            "mode": mode, "key": key, "slots": {}}
    todo = [n for n in names if n not in done]
    written = 0

    def record(complete: bool) -> None:
        all_names = ds.clip_names(None)
        ds.record_stage("phase", dict(info, clips_done=sorted(done), complete=complete and
                                      done >= set(all_names)))

    try:
        for n in tqdm(todo, desc="phase", unit="clip", disable=not progress, dynamic_ncols=True):
            feats = clip_phase_features(params, cfg, stats, ds.clip(n, [key])[key], mode=mode,
                                        batch_size=batch_size)
            ds.write_arrays(n, feats)
            info["slots"] = {k: list(v.shape[1:]) for k, v in feats.items()}
            done.add(n)
            written += 1
            if written % RECORD_EVERY == 0:
                record(False)
    finally:
        if written or not same:
            if not info["slots"]:
                info["slots"] = prior.get("slots", {})
            record(True)
    return {"model": path, "aligned": aligned, "model_sha256": sha, "written": written,
            "skipped": len(names) - len(todo), "done": len(done), "clips": len(ds.clip_names(None))}

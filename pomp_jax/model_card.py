"""The ``source`` record of a packed model's ``model.json``, written by code from what the stages recorded: the
pipeline's command and code state (``DATASET/pipeline.json``, ``provenance.record_run``), the training run
(the checkpoint's meta: model, sizes, schedule, pairs, last losses, its command and code state), the replay
(``simulate`` stage: controller, residual root bound, tracking, the external wrench on the root), the data's
collections and licence (``motion.licences``) and the code state of the pack itself. Nothing is typed by hand;
``extra`` keys (a note, a licence the data's collections do not tell) are added on top.
"""

from __future__ import annotations

from pathlib import Path

from pomp_jax import checkpoint
from pomp_jax.motion.licences import dataset_licences
from pomp_jax.provenance import code_state, read_runs


def training_record(kinematic: str | Path) -> dict:
    """What the checkpoint's meta says about its training run (None fields where it does not say)."""
    meta = checkpoint.load_meta(kinematic)
    tc = meta.get("train_config", {}) or {}
    hist = meta.get("history", []) or []
    last = hist[-1] if hist else {}
    pairs = meta.get("pairs", {}) or {}
    return {"model": f"{meta.get('model')} {meta.get('preset')}", "parameters": meta.get("n_params"),
            "epochs": tc.get("epochs"), "batch_size": tc.get("batch_size"), "lr": (tc.get("optim") or {}).get("lr"),
            "seed": tc.get("seed"), "train_clips": pairs.get("clips"), "train_pairs": pairs.get("pairs"),
            "perturbed": (pairs.get("mix") or {}).get("perturbed_clips"),
            "epochs_done": last.get("epoch"), "train_loss": last.get("train_loss"), "val_loss": last.get("val_loss"),
            "seconds_last_run": round(float(last["seconds"]), 1) if "seconds" in last else None,
            "command": meta.get("command"), "code": meta.get("code")}


def replay_record(manifest: dict) -> dict:
    """The ``simulate`` stage's controller, bound, tracking and external wrench (empty when it did not run)."""
    st = manifest.get("stages", {}).get("simulate") or {}
    if not st:
        return {}
    cfg = st.get("config", {}) or {}
    return {"controller": cfg.get("controller", "pd"), "root_bound": cfg.get("root_bound"),
            "fit_feet": cfg.get("fit_feet", False), "clips": st.get("clips_done"), "frames": st.get("frames"),
            "clip_success_rate": st.get("clip_success_rate"), "mpjpe_mm": st.get("mpjpe_mm"),
            "external_wrench": st.get("external_wrench"), "perturbed_episodes": (
                (manifest.get("stages", {}).get("perturb") or {}).get("episodes_done"))}


def model_source(dataset: str | Path, manifest: dict, kinematic: str | Path, extra: dict | None = None) -> dict:
    """``model.json``'s ``source`` (module doc) for a model packed from ``dataset`` with checkpoint ``kinematic``."""
    runs = read_runs(dataset)
    lic = dataset_licences(manifest)
    rec = {"dataset": str(Path(dataset).resolve()), "sources": manifest.get("sources", []),
           "command": runs[-1].get("command") if runs else None,
           "pipeline_code": runs[-1].get("code") if runs else None,
           "training": training_record(kinematic), "replay": replay_record(manifest),
           "data": lic["data"], "unknown_clips": lic["unknown_clips"], "license": lic["license"],
           "packed_by": code_state()}
    rec.update(extra or {})
    return rec


__all__ = ["model_source", "replay_record", "training_record"]

"""Saved kinematic models (``pomp train`` checkpoints): ``load_model`` for inference, without the trainer.

A checkpoint (.npz) holds (params, optimiser state) and a JSON meta with the model kind, preset, model config,
layout, normalisation, the pair sources, step and history; POMP's Gamma re-estimated after training is stored
beside the training state under ``inference/gamma`` and put into ``params["state"]`` by ``load_model``.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from pomp_jax import checkpoint, nn
from pomp_jax.errors import PompInputError
from pomp_jax.kinematic import data as kdata
from pomp_jax.kinematic.config import KinematicConfig, PFNNConfig
from pomp_jax.kinematic.model import count_params, kinematic_init
from pomp_jax.kinematic.pfnn import pfnn_init
from pomp_jax.motion.layout import MotionLayout

__all__ = ["INFERENCE_GAMMA", "init_params", "n_params", "default_out", "load_model", "store_inference_gamma"]

INFERENCE_GAMMA = "inference/gamma"


def init_params(model: str, cfg, key: jax.Array) -> dict:
    """Fresh parameters of a model kind ("pfnn" or POMP / POMP-MoE) for its config."""
    if model == "pfnn":
        return jax.jit(pfnn_init, static_argnums=1)(key, cfg)
    return jax.jit(kinematic_init, static_argnums=1)(key, cfg)


def n_params(model: str, params: dict) -> int:
    """Trainable parameters (the Gamma table of POMP is not counted)."""
    return nn.count_params(params) if model == "pfnn" else count_params(params)


def default_out(dataset: str | Path, model: str, preset: str) -> Path:
    """DATASET/models/<model>-<preset>.npz."""
    return Path(dataset) / "models" / f"{model}-{preset}.npz"


# checkpoints written before KinematicConfig.ortho_form existed were trained with the cos^2 penalty
LEGACY_ORTHO_FORM = "cosine"


def _config_from_meta(meta: dict):
    mc = dict(meta["model_config"])
    if meta["model"] == "pfnn":
        return PFNNConfig(**mc)
    for k in ("gate_slice", "gate_hidden"):
        if mc.get(k) is not None:
            mc[k] = tuple(mc[k])
    mc["noise_slices"] = tuple(tuple(int(v) for v in r) for r in mc.get("noise_slices", ()))
    mc.setdefault("ortho_form", LEGACY_ORTHO_FORM)
    return KinematicConfig(**mc)


def load_model(path: str | Path) -> tuple[dict, KinematicConfig | PFNNConfig, dict]:
    """(params, model config, meta) of a ``pomp train`` checkpoint; meta["normalisation"] as float32 arrays,
    meta["layout"] as a MotionLayout."""
    meta = checkpoint.load_meta(path)
    if "model_config" not in meta:
        raise PompInputError("not a `pomp train` checkpoint (no model_config in its meta)", path=path)
    cfg = _config_from_meta(meta)
    like = jax.eval_shape(lambda: init_params(meta["model"], cfg, jax.random.PRNGKey(0)))
    like = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), like)
    (params,), _ = checkpoint.load(path, (like,))
    if meta["model"] != "pfnn":
        with np.load(path, allow_pickle=False) as z:
            if INFERENCE_GAMMA in z.files:
                params = dict(params, state={"gamma": z[INFERENCE_GAMMA]})
    meta = dict(meta, normalisation=kdata.norm_from_meta(meta["normalisation"]),
                layout=MotionLayout(**meta["layout"]))
    return params, cfg, meta


def store_inference_gamma(path: Path, gamma, meta: dict) -> None:
    """Add the re-estimated Gamma (key ``inference/gamma``) and a new meta to a fit checkpoint, atomically;
    the training state (params, opt_state) is left as fit wrote it."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[INFERENCE_GAMMA] = np.asarray(gamma)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    checkpoint.atomic_write_npz(path, arrays)

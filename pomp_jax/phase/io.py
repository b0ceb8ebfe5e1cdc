"""Saved PAE models: ``save_model`` / ``load_model`` and where ``pomp train-pae`` puts them.

    DATASET/models/pae.npz            stage 1 (eq. 6), mocap velocities only
    DATASET/models/pae_aligned.npz    stage 2 (eq. 7, --align)
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import checkpoint
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.phase.pae import PAEConfig, Params, input_channels_of, pae_init

__all__ = ["MODEL_DIR", "STAGE1_FILE", "ALIGNED_FILE", "save_model", "load_model", "default_model_path",
           "choose_model"]

MODEL_DIR = "models"
STAGE1_FILE = "pae.npz"
ALIGNED_FILE = "pae_aligned.npz"


def save_model(path, params: Params, cfg: PAEConfig, stats: dict, meta: dict | None = None) -> None:
    """Atomic .npz of the PAE parameters with its config, input channels and normalisation stats."""
    m = dict(meta or {}, pae_config=asdict(cfg), input_channels=input_channels_of(params),
             stats={k: np.asarray(v, np.float64).tolist() for k, v in stats.items()})
    checkpoint.save(path, params, m)


def load_model(path) -> tuple[Params, PAEConfig, dict, dict]:
    """Inverse of ``save_model``: (params, cfg, stats {mean, std}, meta)."""
    meta = checkpoint.load_meta(path)
    if "pae_config" not in meta:
        raise PompInputError("not a PAE model file (no pae_config in its metadata)", path=path)
    cfg = PAEConfig(**meta["pae_config"])
    like = jax.eval_shape(lambda k: pae_init(k, cfg, int(meta["input_channels"])), jax.random.PRNGKey(0))
    like = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), like)
    params, meta = checkpoint.load(path, like)
    stats = {k: np.asarray(v, np.float32) for k, v in meta["stats"].items()}
    return jax.tree_util.tree_map(jnp.asarray, params), cfg, stats, meta


def default_model_path(dataset: str | Path, aligned: bool) -> Path:
    """DATASET/models/pae_aligned.npz (aligned) or DATASET/models/pae.npz."""
    return Path(dataset) / MODEL_DIR / (ALIGNED_FILE if aligned else STAGE1_FILE)


def choose_model(dataset: str | Path, model: str | Path | None = None) -> tuple[Path, bool]:
    """(model path, is_aligned): ``model`` if given, else the aligned model if it exists, else stage 1."""
    if model is not None:
        p = Path(model)
        if not p.exists():
            raise PompInputError("model file not found", path=p)
        return p, bool(checkpoint.load_meta(p).get("aligned", False))
    for aligned in (True, False):
        p = default_model_path(dataset, aligned)
        if p.exists():
            return p, aligned
    raise DatasetError("no PAE model in the dataset; run `pomp train-pae DATASET` first",
                       path=Path(dataset) / MODEL_DIR)

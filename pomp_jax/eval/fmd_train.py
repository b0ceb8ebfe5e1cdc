"""Training the FMD motion encoder (``eval.fmd_encoder``) on a prepared dataset's windows: the config the
dataset's labels ask for, ``pomp_jax.training.fit``, per-head accuracy."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import check_shape
from pomp_jax.eval.fmd_encoder import (FMDEncoderConfig, Params, apply, init, loss_fn, normalization_stats,
                                       num_classes, predict)
from pomp_jax.optim import OptimConfig
from pomp_jax.training import TrainConfig, fit


def dataset_encoder_config(ds, windows: np.ndarray, labels: np.ndarray, *, channels: tuple[int, ...],
                           kernel: int, embed_dim: int, window_seconds: float,
                           joints: tuple[int, ...]) -> FMDEncoderConfig:
    """The encoder config for windows (N, T, D) / labels (N, 2) of dataset ``ds``: a content and a style
    head with at least as many classes as the dataset's vocabulary has labels (at least 2)."""
    heads = tuple(max(2, len(ds.vocab.get(k, [])), h) for k, h in zip(("content", "style"), num_classes(labels)))
    return FMDEncoderConfig(in_dim=windows.shape[2], heads=heads, channels=tuple(channels), kernel=kernel,
                            embed_dim=embed_dim, window_seconds=window_seconds, joints=tuple(joints))


def accuracy(params: Params, cfg: FMDEncoderConfig, windows: np.ndarray, labels: np.ndarray,
             batch_size: int = 512) -> list[float]:
    """Per-head accuracy over labelled windows (labels -1 excluded); NaN for a head with no labels."""
    preds = []
    for i in range(0, len(windows), batch_size):
        preds.append(np.asarray(predict(params, cfg, jnp.asarray(windows[i:i + batch_size]))))
    pred = np.concatenate(preds)
    out = []
    for h in range(labels.shape[1]):
        known = labels[:, h] >= 0
        out.append(float(np.mean(pred[known, h] == labels[known, h])) if known.any() else float("nan"))
    return out


def train_encoder(windows: np.ndarray, labels: np.ndarray, cfg: FMDEncoderConfig, *, epochs: int = 20,
                  batch_size: int = 256, learning_rate: float = 1e-3, weight_decay: float = 1e-4,
                  seed: int = 0, val: tuple[np.ndarray, np.ndarray] | None = None,
                  progress: bool = False, checkpoint_path: str | Path | None = None) -> tuple[Params, list[dict]]:
    """Train the encoder on windows (N, T, D) with labels (N, n_heads); input statistics from ``windows``.

    Runs ``pomp_jax.training.fit`` (AdamW with cosine warm restarts, exact resume from ``checkpoint_path``);
    the frozen input statistics are excluded from the update. Returns (params, history) with one record per
    epoch (``loss``, ``accuracy_<i>`` of the last batch, ``val_error_head0`` = 1 - validation accuracy of the
    first head when ``val`` is given) and, on the last record, ``val_accuracy`` of every head.
    """
    check_shape("windows", windows, (None, None, cfg.in_dim))
    check_shape("labels", labels, (windows.shape[0], len(cfg.heads)))
    mean, std = normalization_stats(jnp.asarray(windows))
    params = init(jax.random.PRNGKey(seed), cfg, mean, std)
    trainable = jax.tree_util.tree_map_with_path(
        lambda path, _: "norm" not in [getattr(p, "key", None) for p in path], params)

    def train_loss(p, batch, key):
        return loss_fn(p, cfg, batch["x"], batch["labels"], None, key=key, train=True)

    def val_error(p, batch):  # fit minimises; report 1 - accuracy of the first head as the validation loss
        _, logits = apply(p, cfg, batch["x"])
        return 1.0 - jnp.mean(jnp.argmax(logits[0], -1) == batch["labels"][:, 0])

    tcfg = TrainConfig(epochs=epochs, batch_size=batch_size, seed=seed, progress=progress,
                       optim=OptimConfig(lr=learning_rate, weight_decay=weight_decay))
    val_data = None if val is None else {"x": np.asarray(val[0]), "labels": np.asarray(val[1])}
    res = fit(train_loss, params, {"x": np.asarray(windows), "labels": np.asarray(labels)}, tcfg,
              val_data=val_data, eval_fn=val_error if val is not None else None,
              checkpoint_path=checkpoint_path, trainable=trainable)
    history = [{"epoch": h["epoch"], "loss": h["train_loss"],
                **({"val_error_head0": h["val_loss"]} if val is not None else {}),
                **{k: v for k, v in h.items() if k.startswith("accuracy_")}} for h in res.history]
    if val is not None and history:
        history[-1]["val_accuracy"] = accuracy(res.params, cfg, *val)
    return res.params, history


__all__ = ["dataset_encoder_config", "accuracy", "train_encoder"]

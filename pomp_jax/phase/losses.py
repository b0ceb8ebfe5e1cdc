"""Losses and training steps of the phase encoding module (POMP section 3.4).

Stage 1 (eq. 6): a PAE learns the phase manifold from motion-capture windows alone,
    L1 = MSE(reconstruction(Q), Q).
Stage 2 (eq. 7, aligned-PAE): the stage-1 encoder is frozen and gives the amplitudes a^k of the mocap window
Q^k; a copy of the stage-1 network (the aligned-PAE, encoder and decoder) is trained on the matching
simulated window Q^s centred on the same frame,
    L2 = MSE(reconstruction(Q^s), Q^s) + w_a MSE(a^s, a^k)
so a simulated pose lands on the phase ellipse (amplitude) of the mocap motion it imitates while keeping
its own timing (phase shift, frequency).

Loss functions follow ``pomp_jax.training``: ``loss_fn(params, batch, key) -> (loss, aux dict)``; batches
are dicts of arrays with a leading batch axis (``phase.data.WindowSource``); ``pomp train-pae`` fits them with
``training.fit``.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.phase.pae import PAEConfig, Params, pae_apply, pae_encode

LossFn = Callable[[Params, dict, Any], tuple[jax.Array, dict]]


def _mse(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.mean(jnp.square(a - b))


def _require(batch: dict, *names: str) -> None:
    missing = [n for n in names if n not in batch]
    if missing:
        raise PompInputError(f"batch lacks {missing}; has {sorted(batch)}", field="batch")


def make_pae_loss(cfg: PAEConfig) -> LossFn:
    """Stage-1 loss over batch {"x": (B, T, 3J)} (normalised mocap windows)."""

    def loss_fn(params: Params, batch: dict, key: Any = None) -> tuple[jax.Array, dict]:
        _require(batch, "x")
        rec = _mse(pae_apply(params, cfg, batch["x"])["reconstruction"], batch["x"])
        return rec, {"reconstruction": rec}

    return loss_fn


def mocap_amplitudes(frozen_params: Params, cfg: PAEConfig, mocap_windows: jax.Array,
                     batch_size: int = 1024) -> np.ndarray:
    """Amplitudes a^k (N, C) of the frozen stage-1 encoder on (N, T, 3J) mocap windows, in chunks."""
    x = np.asarray(mocap_windows)
    return np.concatenate([np.asarray(_amplitudes_jit(frozen_params, cfg, x[i:i + batch_size]))
                           for i in range(0, x.shape[0], batch_size)])


_amplitudes_jit = jax.jit(lambda p, cfg, x: pae_encode(p, cfg, x)["a"], static_argnums=1)


def make_align_loss(cfg: PAEConfig, frozen_params: Params | None = None,
                    amplitude_weight: float = 1.0) -> LossFn:
    """Stage-2 loss (eq. 7) over batch {"sim": (B, T, 3J), "mocap": (B, T, 3J)} or, with the targets
    precomputed by ``mocap_amplitudes``, {"sim", "amp_target": (B, C)}. ``frozen_params`` (stage 1) is
    closed over and never differentiated (stop_gradient), so only the aligned-PAE's parameters train."""
    frozen = None if frozen_params is None else jax.tree_util.tree_map(jax.lax.stop_gradient, frozen_params)

    def loss_fn(params: Params, batch: dict, key: Any = None) -> tuple[jax.Array, dict]:
        _require(batch, "sim")
        if "amp_target" in batch:
            a_k = batch["amp_target"]
        else:
            _require(batch, "mocap")
            if frozen is None:
                raise PompInputError("batch has no 'amp_target' and no frozen stage-1 params were given",
                                     field="batch")
            a_k = jax.lax.stop_gradient(pae_encode(frozen, cfg, batch["mocap"])["a"])
        out = pae_apply(params, cfg, batch["sim"])
        rec = _mse(out["reconstruction"], batch["sim"])
        amp = _mse(out["a"], a_k)
        return rec + amplitude_weight * amp, {"reconstruction": rec, "amplitude": amp}

    return loss_fn


def init_aligned(stage1_params: Params) -> Params:
    """The aligned-PAE starts as a copy of the stage-1 network (encoder, phase head and decoder)."""
    return jax.tree_util.tree_map(jnp.array, stage1_params)


__all__ = ["make_pae_loss", "make_align_loss", "mocap_amplitudes", "init_aligned", "LossFn"]

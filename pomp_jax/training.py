"""A generic training loop: shuffled mini-batches, AdamWR, validation, atomic checkpoints, exact resume,
and data parallelism with ``jax.sharding`` over every device of every process of a run (``distributed``).

Every random choice (the epoch's permutation, the per-step key given to the loss) is derived from
``(seed, global_step)`` alone, so a run that is interrupted and resumed from its checkpoint produces the same
parameters as one that was never interrupted, and the global batch of a step is the same whatever the number of
processes and devices: with P processes, process k reads rows [k B/P, (k+1) B/P) of each global batch of B
samples, the gradient is the mean over all B, process 0 alone writes the checkpoint and every process reads it
on resume.

Loss functions have the signature ``loss_fn(params, batch, key) -> (loss, aux)`` where ``batch`` is a dict of
arrays with a leading batch axis and ``aux`` a dict of scalars (logged). ``eval_fn(params, batch) -> scalar``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from pomp_jax import checkpoint, distributed
from pomp_jax.errors import PompInputError
from pomp_jax.optim import OptimConfig, make_optimizer

LossFn = Callable[[Any, dict, jax.Array], tuple[jax.Array, dict]]


@dataclass(frozen=True)
class TrainConfig:
    """epochs: passes over the training set; batch_size: global batch (split across processes and devices)."""

    epochs: int = 10
    batch_size: int = 1024
    seed: int = 0
    optim: OptimConfig = OptimConfig()
    checkpoint_every_steps: int = 500
    data_parallel: bool = True
    progress: bool = True


@dataclass
class TrainResult:
    params: Any
    history: list[dict]
    global_step: int


def _batch_count(n: int, batch_size: int) -> tuple[int, int]:
    bs = min(batch_size, n)
    return bs, n // bs


def data_mesh(batch_size: int) -> Mesh | None:
    """A 1-D mesh over all devices (every process's, in process order, so each process holds one contiguous
    block of a batch) when there are several and they divide the batch; else None."""
    devices = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
    if len(devices) <= 1:
        return None
    if batch_size % len(devices):
        raise PompInputError(f"batch size {batch_size} is not divisible by the {len(devices)} devices "
                             f"({jax.process_count()} processes)", field="batch_size")
    return Mesh(np.array(devices), ("data",))


class BatchSource:
    """Samples built on demand, for data sets too large to hold as arrays (e.g. PAE windows).

    Subclasses give ``__len__`` (number of samples) and ``take(indices) -> dict of arrays``.
    """

    def __len__(self) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def take(self, indices: np.ndarray) -> dict[str, np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError


class ArraySource(BatchSource):
    """A dict of equally long arrays as a BatchSource."""

    def __init__(self, name: str, data: dict[str, np.ndarray]) -> None:
        self.n = _check_arrays(name, data)
        self.data = data

    def __len__(self) -> int:
        return self.n

    def take(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        return {k: np.asarray(v)[indices] for k, v in self.data.items()}


def as_source(name: str, data) -> BatchSource:
    if isinstance(data, BatchSource):
        if len(data) == 0:
            raise PompInputError("zero samples", field=name)
        return data
    return ArraySource(name, data)


def _check_arrays(name: str, data: dict[str, np.ndarray]) -> int:
    if not data:
        raise PompInputError("no arrays given", field=name)
    sizes = {k: np.shape(v)[0] for k, v in data.items()}
    if len(set(sizes.values())) != 1:
        raise PompInputError(f"arrays disagree on the number of samples: {sizes}", field=name)
    n = next(iter(sizes.values()))
    if n == 0:
        raise PompInputError("zero samples", field=name)
    return n


def make_optimizer_for(cfg: OptimConfig, steps_per_epoch: int, trainable: Any | None = None
                       ) -> optax.GradientTransformation:
    """AdamWR (``optim.make_optimizer``) with the leaves marked False in ``trainable`` frozen (no update)."""
    tx = make_optimizer(cfg, steps_per_epoch)
    if trainable is None:
        return tx
    labels = jax.tree_util.tree_map(lambda t: "train" if t else "frozen", trainable)
    return optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()}, labels)


def make_train_step(loss_fn: LossFn, tx: optax.GradientTransformation) -> Callable:
    """The step ``fit`` runs (jit it): (params, opt_state, batch, key) -> (params, opt_state, loss, aux)."""
    def train_step(params, opt_state, batch, key):
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, key)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, aux
    return train_step


def fit(loss_fn: LossFn, params: Any, train_data: dict[str, np.ndarray] | BatchSource, cfg: TrainConfig, *,
        val_data: dict[str, np.ndarray] | BatchSource | None = None, eval_fn: Callable | None = None,
        checkpoint_path: str | Path | None = None, meta: dict | None = None,
        trainable: Any | None = None) -> TrainResult:
    """Train ``params`` to minimise ``loss_fn`` over ``train_data``.

    If ``checkpoint_path`` exists, training resumes from it (parameters, optimiser state, step, history).
    A checkpoint is written every ``cfg.checkpoint_every_steps`` steps, at the end of every epoch, and when the
    run is interrupted (KeyboardInterrupt), always atomically. ``trainable``, a pytree of bools shaped like
    ``params``, freezes the leaves marked False (no update, no weight decay), e.g. stored statistics.
    """
    train_src = as_source("train_data", train_data)
    val_src = None if val_data is None else as_source("val_data", val_data)
    n = len(train_src)
    batch_size, steps_per_epoch = _batch_count(n, cfg.batch_size)
    total_steps = steps_per_epoch * cfg.epochs
    tx = make_optimizer_for(cfg.optim, steps_per_epoch, trainable)
    opt_state = tx.init(params)
    global_step = 0
    history: list[dict] = []
    epoch_losses: list[float] = []          # this epoch's step losses so far (checkpointed: a resumed epoch's mean)
    meta = dict(meta or {})
    meta["train_config"] = json.loads(json.dumps(asdict(cfg), default=str))

    ckpt = Path(checkpoint_path) if checkpoint_path else None
    if ckpt is not None and ckpt.exists():
        (params, opt_state), saved = checkpoint.load(ckpt, (params, opt_state))
        global_step = int(saved.get("global_step", 0))
        history = list(saved.get("history", []))
        epoch_losses = [float(v) for v in saved.get("epoch_losses", [])]
        if saved.get("steps_per_epoch") not in (None, steps_per_epoch):
            raise PompInputError(f"checkpoint was made with {saved['steps_per_epoch']} steps per epoch, this "
                                 f"run has {steps_per_epoch} (different data or batch size)", path=ckpt)

    mesh = data_mesh(batch_size) if cfg.data_parallel else None
    if mesh is not None:
        replicated = NamedSharding(mesh, PartitionSpec())
        sharded = NamedSharding(mesh, PartitionSpec("data"))
        params = jax.device_put(params, replicated)
        opt_state = jax.device_put(opt_state, replicated)

    n_proc, proc = jax.process_count(), jax.process_index()
    writer = distributed.is_writer()

    def put_batch(src: BatchSource, idx: np.ndarray) -> dict[str, jax.Array]:
        """The samples ``idx`` of a global batch as device arrays; with several processes each reads its own
        contiguous share only. A batch the devices do not divide (a short validation set) is replicated."""
        if mesh is None:
            return {k: jnp.asarray(v) for k, v in src.take(idx).items()}
        if len(idx) % mesh.size:
            return {k: jax.make_array_from_process_local_data(replicated, v) for k, v in src.take(idx).items()}
        if n_proc == 1:
            return {k: jax.device_put(v, sharded) for k, v in src.take(idx).items()}
        share = len(idx) // n_proc
        local = src.take(idx[proc * share:(proc + 1) * share])
        return {k: jax.make_array_from_process_local_data(sharded, v, (len(idx),) + np.shape(v)[1:])
                for k, v in local.items()}

    train_step = jax.jit(make_train_step(loss_fn, tx))
    eval_jit = jax.jit(eval_fn) if eval_fn is not None else None
    root_key = jax.random.PRNGKey(cfg.seed)

    def save(step: int) -> None:
        if ckpt is None or not writer:
            return
        m = dict(meta, global_step=step, history=history, steps_per_epoch=steps_per_epoch,
                 epoch_losses=epoch_losses)
        checkpoint.save(ckpt, (jax.device_get(params), jax.device_get(opt_state)), m)

    def validate() -> float | None:
        if val_src is None or eval_jit is None:
            return None
        nv = len(val_src)
        vbs = min(batch_size, nv)
        tot, cnt = 0.0, 0
        for s in range(0, nv - vbs + 1, vbs):
            b = put_batch(val_src, np.arange(s, s + vbs))
            tot += float(eval_jit(params, b)) * vbs
            cnt += vbs
        return tot / max(cnt, 1)

    bar = None
    if cfg.progress and writer:
        bar = tqdm(total=total_steps, initial=global_step, unit="step", dynamic_ncols=True)
    try:
        t0 = time.perf_counter()
        while global_step < total_steps:
            epoch, in_epoch = divmod(global_step, steps_per_epoch)
            perm = np.asarray(jax.random.permutation(jax.random.fold_in(root_key, 2 * epoch), n))
            idx = perm[in_epoch * batch_size:(in_epoch + 1) * batch_size]
            batch = put_batch(train_src, idx)
            key = jax.random.fold_in(jax.random.fold_in(root_key, 2 * epoch + 1), in_epoch)
            params, opt_state, loss, aux = train_step(params, opt_state, batch, key)
            global_step += 1
            lf = float(loss)
            if not math.isfinite(lf):
                raise FloatingPointError(f"loss became {lf} at step {global_step}; last checkpoint kept")
            epoch_losses.append(lf)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(epoch=epoch + 1, loss=f"{lf:.4g}")
            if global_step % steps_per_epoch == 0:
                rec = {"epoch": epoch + 1, "step": global_step, "train_loss": float(np.mean(epoch_losses)),
                       "val_loss": validate(), "seconds": time.perf_counter() - t0,
                       **{k: float(v) for k, v in aux.items()}}
                history.append(rec)
                epoch_losses.clear()
                save(global_step)
            elif cfg.checkpoint_every_steps and global_step % cfg.checkpoint_every_steps == 0:
                save(global_step)
    except KeyboardInterrupt:
        save(global_step)
        raise
    finally:
        if bar is not None:
            bar.close()
    distributed.barrier("fit: checkpoint written")         # every process may read it from here on
    return TrainResult(jax.device_get(params), history, global_step)


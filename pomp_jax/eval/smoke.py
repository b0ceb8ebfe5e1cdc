"""Tiny synthetic dataset and models for the ``--smoke`` modes of the experiments and for the tests.

``smoke_dataset`` writes procedural walks / turns / runs (``motion.synthetic.synthetic_walk``) in two
styles under Bandai-style names chosen so that the hash split gives train, validation and test clips, and
prepares them at 30 fps. ``smoke_models`` trains POMP, POMP-MoE and PFNN of a few thousand parameters on it
(``--no-phase``; untrained by default, or a few epochs), ``smoke_encoder`` a tiny FMD encoder. Nothing here
is a result: numbers from these models only show that the pipeline runs.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import jax
import numpy as np

from pomp_jax import checkpoint
from pomp_jax.errors import PompInputError
from pomp_jax.eval.fmd_encoder import dataset_windows, init, save_encoder
from pomp_jax.eval.fmd_train import dataset_encoder_config, train_encoder
from pomp_jax.kinematic import data as kdata
from pomp_jax.kinematic.diffusion import initial_gamma
from pomp_jax.kinematic.io import init_params, n_params
from pomp_jax.kinematic.train import TrainOptions, model_config, train_model
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.canonical import body_joints
from pomp_jax.motion.dataset import PrepareConfig, prepare
from pomp_jax.motion.prepared import PreparedDataset, split_of
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.phase.io import save_model as save_pae
from pomp_jax.phase.pae import PAEConfig, pae_init

# A tiny model config (kinematic.train.TrainOptions.model_changes), as tests/test_kinematic_cli.py's.
TINY = (("gate_hidden", (8,)), ("expert_hidden", 16), ("d_w", 16), ("den_hidden", 16), ("time_dim", 8),
        ("n_diffusion", 10), ("train_steps", 1), ("sample_steps", 1), ("n_experts", 4))
TINY_PFNN = (("hidden", 16),)
CONTENTS = {"walk": dict(speed_mps=1.2, step_hz=0.9), "run": dict(speed_mps=2.6, step_hz=1.4),
            "walk-turn-left": dict(speed_mps=1.0, step_hz=0.9, turn_rate=0.6)}
STYLES = ("normal", "happy")


def smoke_names(per_split: dict[str, int] | None = None) -> dict[str, str]:
    """{clip name: split} with ``per_split`` clips per split ({"train": 6, "val": 1, "test": 3} default),
    cycling through contents and styles."""
    want = dict(per_split or {"train": 6, "val": 1, "test": 3})
    got: dict[str, str] = {}
    counts = {k: 0 for k in want}
    combos = [(c, s) for c in CONTENTS for s in STYLES]
    for k in range(5000):
        c, s = combos[k % len(combos)]
        name = f"{c}_{s}_{k:03d}"
        sp = split_of(name, (0.8, 0.1))
        if counts.get(sp, 10 ** 9) < want.get(sp, 0):
            got[name] = sp
            counts[sp] += 1
        if counts == want:
            return got
    raise PompInputError(f"could not find names for {want}", field="per_split")


def smoke_dataset(root: str | Path, seconds: float = 3.0, per_split: dict[str, int] | None = None):
    """Prepared dataset (30 fps) of synthetic clips under ``root``/ds (reused if already there)."""
    root = Path(root)
    out = root / "ds"
    if (out / "manifest.json").exists():
        return PreparedDataset(out)
    src = root / "src"
    src.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(smoke_names(per_split)):
        kw = dict(CONTENTS[name.split("_")[0]])
        kw["speed_mps"] = kw["speed_mps"] * (1.0 + 0.05 * (i % 3))
        write_bvh(src / f"{name}.bvh", synthetic_walk(seconds=seconds, fps=30.0, name=name, **kw))
    prepare(src, out, PrepareConfig(target_fps=30.0), progress=False)
    return PreparedDataset(out)


def untrained_checkpoint(ds, model: str, path: str | Path, seed: int = 0,
                         model_changes: tuple | None = None) -> Path:
    """A ``pomp train``-format checkpoint of a randomly initialised model (``_numpy_init``: host-side, no
    compile) with the training split's real normalisation and pair metadata (``--no-phase``): everything
    ``load_model`` and the evaluation read. For plumbing tests and ``--smoke`` runs only."""
    pcfg = kdata.PairsConfig(use_phase=False)
    train = kdata.build_pairs(ds, "train", pcfg)
    norm = kdata.normalisation(train.x, train.y, pcfg.std_floor)
    changes = (TINY_PFNN if model == "pfnn" else TINY) if model_changes is None else model_changes
    cfg = model_config(model, "small", train.layout, 0.3, **dict(changes))
    params = _numpy_init(jax.eval_shape(lambda: init_params(model, cfg, jax.random.PRNGKey(seed))), cfg, seed)
    count = n_params(model, params)
    meta = {"model": model, "preset": "small", "model_config": json.loads(json.dumps(asdict(cfg))),
            "layout": asdict(train.layout), "normalisation": kdata.norm_to_meta(norm), "pairs": train.meta,
            "dataset": str(Path(ds.path).resolve()), "n_params": count, "untrained": True, "history": []}
    checkpoint.save(path, (jax.device_get(params),), meta)
    return Path(path)


def _numpy_init(shapes, cfg, seed: int) -> dict:
    """Random parameters of the tree ``shapes`` drawn on the host (no XLA compile): kernels normal with
    variance 1 / fan-in (a conv's fan-in includes its kernel), biases 0, layer-norm scales 1, and the
    Analytic-DPM Gamma table at its initial value."""
    rng = np.random.default_rng(seed)

    def leaf(path, sd):
        names = [str(getattr(k, "key", getattr(k, "idx", ""))) for k in path]
        shape = tuple(sd.shape)
        if names[-1] == "gamma":
            return np.asarray(initial_gamma(cfg), sd.dtype)
        if names[-1] in ("b", "bias"):
            return np.zeros(shape, sd.dtype)
        if names[-1] == "scale":
            return np.ones(shape, sd.dtype)
        if len(shape) >= 2:
            fan_in = shape[-2] * (shape[0] if any(n.startswith("conv") for n in names) else 1)
            return (rng.standard_normal(shape) / np.sqrt(fan_in)).astype(sd.dtype)
        return (0.1 * rng.standard_normal(shape)).astype(sd.dtype)

    return jax.tree_util.tree_map_with_path(leaf, shapes)


def smoke_models(ds, out_dir: str | Path, models=("pomp", "pomp-moe", "pfnn"), epochs: int = 0,
                 batch_size: int = 64, log=lambda s: None) -> dict[str, Path]:
    """Tiny models (``--no-phase``): ``epochs`` = 0 writes untrained checkpoints (``untrained_checkpoint``,
    seconds), > 0 trains them with ``pomp train`` (a compile of minutes on a 2-core CPU). Existing files
    are kept. Returns {model: path}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for m in models:
        path = out_dir / f"{m}-smoke{'' if epochs else '-untrained'}.npz"
        if not path.exists():
            if epochs == 0:
                untrained_checkpoint(ds, m, path)
            else:
                opts = TrainOptions(model=m, epochs=epochs, batch_size=batch_size, progress=False,
                                    gamma_frames=64, checkpoint_every_steps=0, pairs=kdata.PairsConfig(use_phase=False),
                                    model_changes=TINY_PFNN if m == "pfnn" else TINY)
                train_model(ds.path, path, opts, log=log)
        paths[m] = path
    return paths


def smoke_encoder(ds, path: str | Path, epochs: int = 0, seconds: float = 1.0) -> Path:
    """A tiny FMD encoder (16-wide convolutions) with the train split's input statistics; ``epochs`` = 0
    leaves it untrained (random features: FMD is still a distance, it just means less), > 0 trains it as
    ``pomp fmd-encoder`` does."""
    path = Path(path)
    if path.exists():
        return path
    joints = tuple(body_joints(ds.skeleton()))
    x, y = dataset_windows(ds, "train", seconds=seconds, stride_seconds=0.25, joints=joints)
    cfg = dataset_encoder_config(ds, x, y, channels=(16,), kernel=3, embed_dim=8, window_seconds=seconds,
                                 joints=joints)
    if epochs > 0:
        params, hist = train_encoder(x, y, cfg, epochs=epochs, batch_size=64)
    else:
        mean, std = x.reshape(-1, x.shape[2]).mean(0), np.maximum(x.reshape(-1, x.shape[2]).std(0), 1e-3)
        params, hist = init(jax.random.PRNGKey(0), cfg, mean, std), []
    save_encoder(path, params, cfg, {"dataset": str(ds.path), "history": hist, "fps": ds.fps, "smoke": True})
    return path


def smoke_pae(ds, path: str | Path, checkpoint_path: str | Path, seed: int = 0) -> Path:
    """An untrained aligned-PAE stand-in matching the layout of ``checkpoint_path`` (its phase channels and
    trajectory samples), a 1 s window at the dataset's fps, unit statistics: lets a smoke run switch the loop's
    phase encoding module on. Existing files are kept."""
    path = Path(path)
    if path.exists():
        return path
    lay = checkpoint.load_meta(checkpoint_path)["layout"]
    j = ds.skeleton().num_joints
    cfg = PAEConfig(fps=float(ds.fps), window_seconds=1.0, latent_channels=int(lay["phase_channels"]),
                    trajectory_samples=int(lay["trajectory_samples"]), kernel_size=2 * int(round(0.125 * ds.fps)) + 1)
    stats = {"mean": np.zeros(3 * j, np.float32), "std": np.ones(3 * j, np.float32)}
    save_pae(path, pae_init(jax.random.PRNGKey(seed), cfg, 3 * j), cfg, stats, {"untrained": True, "smoke": True})
    return path


__all__ = ["TINY", "TINY_PFNN", "smoke_names", "smoke_dataset", "untrained_checkpoint", "smoke_models",
           "smoke_encoder", "smoke_pae"]

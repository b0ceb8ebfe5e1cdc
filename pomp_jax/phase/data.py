"""PAE training data: velocity windows of a prepared dataset, cut per batch (``WindowSource``).

Windows are never materialised for the whole set (Bandai-2's 567k training frames would be ~18 GB of 121-frame
windows): ``WindowSource`` keeps each clip's normalised velocities once, edge padded by H frames, and cuts the
windows of a batch on demand (``pomp_jax.training.BatchSource``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.phase.losses import mocap_amplitudes
from pomp_jax.phase.pae import PAEConfig, Params
from pomp_jax.phase.window import STD_FLOOR
from pomp_jax.training import BatchSource

__all__ = ["WindowSource", "dataset_source", "model_stats", "amplitude_targets", "aligned_source"]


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
    return np.concatenate([mocap_amplitudes(params, cfg, b[key], batch_size) for _, b in src.batches(batch_size)])


def aligned_source(ds, stage1: Params, cfg: PAEConfig, stats: dict, split: str, stride: int = 1) -> WindowSource:
    """The aligned-PAE's (eq. 7) pairs of ``split``: {"sim": (B, T, D) simulated velocity windows,
    "amp_target": (B, C) the frozen stage-1 encoder's amplitudes a^k on the matching mocap windows}; frames
    flagged in ``sim_failed`` are dropped."""
    src = dataset_source(ds, cfg, stats, split, stride, {"sim": "sim_velocities", "mocap": "velocities"},
                         drop_failed=True)
    return src.select(["sim"], {"amp_target": amplitude_targets(stage1, cfg, src)})

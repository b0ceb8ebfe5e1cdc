"""Read access to a prepared dataset folder (what ``pomp prepare`` writes, see ``motion/dataset.py``).

``manifest.json`` (format version, prepare config, skeleton, label vocabularies, one record per clip),
``clips/NAME.npz`` (the clip's arrays) and ``stats.npz`` (training-split mean and std per feature).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from pomp_jax.checkpoint import atomic_write_npz, atomic_write_text
from pomp_jax.errors import DatasetError
from pomp_jax.motion.types import Skeleton

__all__ = ["FORMAT_VERSION", "PreparedDataset", "describe", "split_of"]

FORMAT_VERSION = 1


def split_of(name: str, split: tuple[float, float]) -> str:
    """Deterministic clip-level split from a hash of the clip name (mirrors follow their source)."""
    base = name.removesuffix("_mirror")
    u = int.from_bytes(hashlib.sha256(base.encode()).digest()[:8], "big") / 2**64
    return "train" if u < split[0] else ("val" if u < split[0] + split[1] else "test")


class PreparedDataset:
    """Read access to a prepared dataset folder.

    >>> ds = PreparedDataset("data/bandai2")
    >>> batch = ds.load(["positions", "velocities"], split="train")   # dict of (N_frames, ...) arrays
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        mpath = self.path / "manifest.json"
        if not mpath.exists():
            raise DatasetError("not a prepared dataset (no manifest.json); run `pomp prepare SRC OUT` first",
                               path=self.path)
        try:
            self.manifest = json.loads(mpath.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"manifest is not valid JSON ({e.msg})", path=mpath, line=e.lineno) from None
        if self.manifest.get("format_version") != FORMAT_VERSION:
            raise DatasetError(f"format version {self.manifest.get('format_version')}, expected "
                               f"{FORMAT_VERSION}", path=mpath, field="format_version")

    @property
    def vocab(self) -> dict[str, list[str]]:
        return self.manifest.get("vocab", {})

    @property
    def fps(self) -> float:
        return float(self.manifest["prepare_config"]["target_fps"])

    def skeleton(self) -> Skeleton:
        """The dataset's skeleton (offsets float32, as stored)."""
        s = self.manifest["skeleton"]
        return Skeleton(tuple(s["names"]), tuple(s["parents"]), np.asarray(s["offsets"], np.float32))

    def clip_names(self, split: str | None = None) -> list[str]:
        return sorted(n for n, c in self.manifest["clips"].items() if split in (None, c["split"]))

    def array_names(self, name: str) -> list[str]:
        """Names of the arrays stored for clip ``name`` (sorted; the file is opened, not read)."""
        try:
            rec = self.manifest["clips"][name]
        except KeyError:
            raise DatasetError(f"no clip {name!r}", path=self.path / "manifest.json", field="clips") from None
        with np.load(self.path / rec["file"], allow_pickle=False) as z:
            return sorted(z.files)

    def clip(self, name: str, keys: list[str] | None = None, optional: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """The arrays of one clip, plus ``content``/``style`` ids per frame (-1 where unlabelled): from the
        clip's labels, unless the clip file stores its own per-frame array (perturbed episodes do).
        ``optional``: more arrays, read when the clip has them (e.g. ``ground_height``)."""
        try:
            rec = self.manifest["clips"][name]
        except KeyError:
            raise DatasetError(f"no clip {name!r}", path=self.path / "manifest.json", field="clips") from None
        path = self.path / rec["file"]
        with np.load(path, allow_pickle=False) as z:
            wanted = z.files if keys is None else keys
            missing = [k for k in wanted if k not in z.files and k not in ("content", "style")]
            if missing:
                raise DatasetError(f"missing arrays {missing}; has {sorted(z.files)} (run the stage that "
                                   "writes them)", path=path)
            out = {k: z[k] for k in [*wanted, *optional] if k in z.files}
        f = rec["frames"]
        for k in ("content", "style"):
            if (keys is None or k in keys) and k not in out:
                lab = rec["labels"].get(k)
                out[k] = np.full(f, self.vocab.get(k, []).index(lab) if lab is not None else -1, np.int32)
        return out

    def load(self, keys: list[str], split: str | None = None) -> dict[str, np.ndarray]:
        """Concatenate ``keys`` over every clip of ``split`` (frames on axis 0), plus ``clip_id`` and
        ``frame`` (index of the clip in ``clip_names(split)`` and frame within the clip)."""
        names = self.clip_names(split)
        if not names:
            raise DatasetError(f"no clips in split {split!r}", path=self.path)
        parts: dict[str, list] = {k: [] for k in keys}
        cid, fr = [], []
        for i, n in enumerate(names):
            c = self.clip(n, keys)
            for k in keys:
                parts[k].append(c[k])
            f = self.manifest["clips"][n]["frames"]
            cid.append(np.full(f, i, np.int32))
            fr.append(np.arange(f, dtype=np.int32))
        out = {k: np.concatenate(v) for k, v in parts.items()}
        out["clip_id"], out["frame"] = np.concatenate(cid), np.concatenate(fr)
        return out

    def write_arrays(self, name: str, arrays: dict[str, np.ndarray]) -> None:
        """Add or replace arrays of one clip (atomic rewrite of its file). Leading axis must be the clip's
        frame count; later stages use this to fill their slots (see ``features.LATER_SLOTS``)."""
        rec = self.manifest["clips"].get(name)
        if rec is None:
            raise DatasetError(f"no clip {name!r}", path=self.path / "manifest.json", field="clips")
        for k, a in arrays.items():
            if np.shape(a)[:1] != (rec["frames"],):
                raise DatasetError(f"array {k!r} has shape {np.shape(a)}, expected ({rec['frames']}, ...)",
                                   path=self.path / rec["file"], field=k)
        path = self.path / rec["file"]
        with np.load(path, allow_pickle=False) as z:
            merged = {k: z[k] for k in z.files}
        merged.update({k: np.asarray(v) for k, v in arrays.items()})
        atomic_write_npz(path, merged)

    def record_stage(self, stage: str, info: dict) -> None:
        """Record that ``stage`` ran (its config, model hash, counts) in the manifest, atomically."""
        self.manifest.setdefault("stages", {})[stage] = info
        atomic_write_text(self.path / "manifest.json", json.dumps(self.manifest, indent=1))

    def has_arrays(self, keys: list[str]) -> bool:
        """Whether every clip file holds all of ``keys`` (checks the first clip of each split)."""
        for split in ("train", "val", "test"):
            names = self.clip_names(split)
            if names:
                with np.load(self.path / self.manifest["clips"][names[0]]["file"], allow_pickle=False) as z:
                    if not set(keys) <= set(z.files):
                        return False
        return True

    def stats(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{key: (mean, std)} over the training split, each flattened per frame."""
        path = self.path / "stats.npz"
        if not path.exists():
            raise DatasetError("no stats.npz (the prepare stage did not finish)", path=path)
        with np.load(path, allow_pickle=False) as z:
            keys = {k.split("/")[0] for k in z.files}
            return {k: (z[f"{k}/mean"], z[f"{k}/std"]) for k in keys}


def describe(ds: PreparedDataset) -> str:
    """A short human-readable summary of a prepared dataset."""
    m = ds.manifest
    by_split: dict[str, int] = {}
    for c in m["clips"].values():
        by_split[c["split"]] = by_split.get(c["split"], 0) + c["frames"]
    return (f"{ds.path}: {len(m['clips'])} clips, {sum(by_split.values())} frames at {ds.fps:g} fps "
            f"({', '.join(f'{k} {v}' for k, v in sorted(by_split.items()))}); {len(m['failures'])} failed; "
            f"joints {len(m['skeleton']['names'])}; stages {sorted(m['stages'])}")

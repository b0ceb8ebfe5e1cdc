"""A dataset stage split over machines: ``--shard K/N`` gives each of N processes a fixed share of the clips.

Shard K of N owns the clips whose name hashes to K (``shard_of``): the share depends on the clip's name alone,
not on the order or number of the other clips, so N machines pointed at the same sources and the same dataset
folder (a shared file system) do disjoint work. A shard writes its clips' files (each clip file has one owner)
and its own record, ``DATASET/shards/STAGE.K-of-N.json`` (atomic rewrites), never ``manifest.json``; the same
command without ``--shard`` then merges the records into the manifest (doing whatever a shard left undone) and
deletes them, leaving the dataset one machine would have made.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from pomp_jax.checkpoint import atomic_write_text
from pomp_jax.errors import DatasetError, PompInputError

__all__ = ["Shard", "shard_argument", "shard_of", "record_path", "write_record", "read_records", "fold_clips", "remove_records"]

SHARD_DIR = "shards"


def shard_of(name: str, count: int) -> int:
    """Which of ``count`` shards owns clip ``name`` (a hash of the name, independent of the split's)."""
    return int.from_bytes(hashlib.sha256(b"shard:" + name.encode()).digest()[:8], "big") % count


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` (0-based) of ``count``."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if not (self.count >= 1 and 0 <= self.index < self.count):
            raise PompInputError(f"shard {self.index}/{self.count}: expected K/N with 0 <= K < N", field="--shard")

    @classmethod
    def parse(cls, text: str) -> "Shard":
        """``"K/N"`` -> Shard(K, N)."""
        m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
        if not m:
            raise PompInputError(f"expected K/N (e.g. 0/4, K counted from 0), got {text!r}", field="--shard")
        return cls(int(m.group(1)), int(m.group(2)))

    def owns(self, name: str) -> bool:
        return shard_of(name, self.count) == self.index

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def shard_argument(text: str) -> Shard:
    """``--shard K/N`` for argparse (``type=shard_argument``)."""
    try:
        return Shard.parse(text)
    except PompInputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def record_path(root: str | Path, stage: str, shard: Shard) -> Path:
    return Path(root) / SHARD_DIR / f"{stage}.{shard.index}-of-{shard.count}.json"


def write_record(root: str | Path, stage: str, shard: Shard, record: dict) -> Path:
    """Write shard ``shard``'s record of ``stage`` atomically (``shard`` added as [K, N]); its path."""
    path = record_path(root, stage, shard)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps({**record, "shard": [shard.index, shard.count]}, indent=1))
    return path


def read_records(root: str | Path, stage: str) -> list[tuple[Path, dict]]:
    """Every shard record of ``stage`` in the dataset folder ``root`` (sorted by file name)."""
    out = []
    for path in sorted((Path(root) / SHARD_DIR).glob(f"{stage}.*-of-*.json")):
        try:
            out.append((path, json.loads(path.read_text())))
        except json.JSONDecodeError as e:
            raise DatasetError(f"shard record is not valid JSON ({e.msg})", path=path, line=e.lineno) from None
    return out


def fold_clips(root: str | Path, stage: str, into: dict, keep: Callable[[dict], bool] = lambda record: True,
               key: str = "clips") -> list[Path]:
    """Add the per-clip entries (``record[key]``) of every shard record of ``stage`` that ``keep`` accepts to
    ``into``; the records' paths."""
    used = []
    for path, rec in read_records(root, stage):
        if keep(rec):
            into.update(rec.get(key, {}))
            used.append(path)
    return used


def remove_records(root: str | Path, stage: str, paths: list[Path] | None = None) -> None:
    """Delete the shard records of ``stage`` (all, or ``paths``) once they are merged."""
    for path in ([p for p, _ in read_records(root, stage)] if paths is None else paths):
        Path(path).unlink(missing_ok=True)
    folder = Path(root) / SHARD_DIR
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()

"""Atomic checkpoints of pytrees as ``.npz`` (no pickle) with a JSON metadata record.

A checkpoint is one file ``NAME.npz`` holding every leaf under its pytree path key plus a ``__meta__``
entry (UTF-8 JSON: config, step, anything JSON-serialisable). It is written to a temporary file in the
same folder, fsynced and renamed, so an interrupted write never leaves a half checkpoint behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from pomp_jax.errors import PompInputError

_META = "__meta__"


def _key_str(path) -> str:
    parts = []
    for p in path:
        if isinstance(p, jax.tree_util.DictKey):
            parts.append(str(p.key))
        elif isinstance(p, jax.tree_util.SequenceKey):
            parts.append(str(p.idx))
        elif isinstance(p, jax.tree_util.GetAttrKey):
            parts.append(p.name)
        else:
            parts.append(str(p))
    return "/".join(parts) or "_"


def flatten_to_arrays(tree: Any) -> dict[str, np.ndarray]:
    """Pytree -> {path: numpy array}. Paths are '/'-joined dict keys and sequence indices."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {_key_str(path): np.asarray(leaf) for path, leaf in leaves}


def public_mode() -> int:
    """0o666 less the process umask: what a plain ``open(path, "w")`` would have given."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        os.chmod(tmp, public_mode())
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.chmod(tmp, public_mode())
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save(path: str | Path, tree: Any, meta: dict | None = None) -> None:
    """Save a pytree and JSON-serialisable ``meta`` atomically to ``path`` (.npz)."""
    arrays = flatten_to_arrays(tree)
    if _META in arrays:
        raise ValueError(f"pytree key {_META!r} is reserved")
    arrays[_META] = np.frombuffer(json.dumps(meta or {}).encode(), dtype=np.uint8)
    atomic_write_npz(path, arrays)


def load_meta(path: str | Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return json.loads(bytes(z[_META]).decode())


def load(path: str | Path, like: Any) -> tuple[Any, dict]:
    """Load a checkpoint into the structure of ``like`` (a pytree of the same shape). Returns (tree, meta).

    Raises PompInputError naming the file and the key when a leaf is missing or has another shape.
    """
    path = Path(path)
    if not path.exists():
        raise PompInputError("checkpoint not found", path=path)
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z[_META]).decode()) if _META in z else {}
        leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(like)
        out = []
        for p, leaf in leaves_with_path:
            k = _key_str(p)
            if k not in z:
                raise PompInputError(f"missing array {k!r}", path=path, field=k)
            arr = z[k]
            if tuple(arr.shape) != tuple(np.shape(leaf)):
                raise PompInputError(f"shape {arr.shape}, expected {np.shape(leaf)}", path=path, field=k)
            out.append(arr)
    return jax.tree_util.tree_unflatten(treedef, out), meta

"""Shared fixtures. Real-data tests read POMP_DATA (default ../shared/data next to the repository).

Where the data is missing they skip with instructions, unless POMP_REQUIRE_DATA=1 (set by .ci/run), in
which case they fail.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
HOW_TO_GET = (
    "Real motion-capture data not found at {path}. Set POMP_DATA to a folder laid out like the project's "
    "shared data (bandai-namco/*.tar.xz, cmu/cmu31-120fps/*.bvh, cmu/daz43-60fps/*.bvh, "
    "deepmimic/motions/*.txt); see docs/data.md for where each dataset is published."
)


def data_root_path() -> Path:
    return Path(os.environ.get("POMP_DATA", REPO.parent / "shared" / "data")).resolve()


def require(path: Path) -> Path:
    """Return ``path`` if it exists; otherwise skip (or fail when POMP_REQUIRE_DATA=1)."""
    if path.exists():
        return path
    msg = HOW_TO_GET.format(path=path)
    if os.environ.get("POMP_REQUIRE_DATA") == "1":
        pytest.fail(msg)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def data_root() -> Path:
    return require(data_root_path())


def first_tar_members(archive: Path, n: int, suffix: str = ".bvh") -> list[tuple[str, bytes]]:
    """(file name, bytes) of the first ``n`` members ending in ``suffix`` of a tar archive (streamed)."""
    import tarfile

    out: list[tuple[str, bytes]] = []
    with tarfile.open(archive, "r:*") as tar:
        for m in tar:
            if m.isfile() and m.name.endswith(suffix):
                out.append((Path(m.name).name, tar.extractfile(m).read()))
                if len(out) == n:
                    break
    return out


_XLA_CACHE_KEYS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
                   "jax_persistent_cache_min_entry_size_bytes")


@contextlib.contextmanager
def persistent_xla_cache(directory):
    """Use a persistent XLA compilation cache in ``directory`` (every program cached), restoring the previous
    settings afterwards. Test modules that compile the same programs repeatedly wrap themselves in it."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    old = {k: jax.config.values[k] for k in _XLA_CACHE_KEYS}
    cc.reset_cache()
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    try:
        yield
    finally:
        for k, v in old.items():
            jax.config.update(k, v)
        cc.reset_cache()

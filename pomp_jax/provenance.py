"""Where a result came from: the code state (git commit of the checkout, whether it differs from it) and file
hashes, recorded by code in every result JSON."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def code_state() -> dict:
    """{"commit": HEAD of the checkout the package runs from (None outside a git checkout), "dirty": whether
    tracked files differ from it (None when unknown), "version": the package version}."""
    head = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if head else None
    try:
        version = metadata.version("pomp-jax")
    except metadata.PackageNotFoundError:          # run from a source tree that is not installed
        version = None
    return {"commit": head, "dirty": None if status is None else bool(status), "version": version}


def head_tags() -> list[str] | None:
    """The git tags pointing at HEAD (sorted; None outside a git checkout)."""
    out = _git("tag", "--points-at", "HEAD")
    return None if out is None else sorted(t for t in out.splitlines() if t)

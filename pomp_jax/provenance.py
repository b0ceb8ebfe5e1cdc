"""Where a result came from: the code state (git commit of the checkout, whether it differs from it) and file
hashes, recorded by code in every result JSON."""

from __future__ import annotations

import subprocess
from pathlib import Path

from pomp_jax import __version__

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
    return {"commit": head, "dirty": None if status is None else bool(status), "version": __version__}

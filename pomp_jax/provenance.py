"""Where a result came from: the code state (git commit of the checkout, whether it differs from it) and file
hashes, recorded by code in every result JSON; the pipeline's run records (OUT/pipeline.json)."""

from __future__ import annotations

import json
import subprocess
from importlib import metadata
from pathlib import Path

from pomp_jax.checkpoint import atomic_write_text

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


PIPELINE_RECORD = "pipeline.json"
KEEP_RUNS = 20


def record_run(out: str | Path, run: dict) -> None:
    """Write (atomically) ``run`` as the latest entry of OUT/pipeline.json's ``runs`` (``pomp pipeline``: its
    command, the code state and each stage's command, exit status and seconds; the last ``KEEP_RUNS`` runs),
    read back by ``model_card.model_source``. Nothing is written before the prepare stage has made OUT."""
    path = Path(out) / PIPELINE_RECORD
    if not path.parent.is_dir():
        return
    runs = read_runs(out)
    if runs and runs[-1].get("started") == run["started"] and runs[-1].get("command") == run["command"]:
        runs = runs[:-1]
    atomic_write_text(path, json.dumps({"runs": (runs + [run])[-KEEP_RUNS:]}, indent=1))


def read_runs(out: str | Path) -> list[dict]:
    """OUT/pipeline.json's runs, oldest first ([] when there is none or it is not a pipeline record)."""
    path = Path(out) / PIPELINE_RECORD
    try:
        runs = json.loads(path.read_text()).get("runs", [])
    except (OSError, ValueError, AttributeError):
        return []
    return runs if isinstance(runs, list) else []

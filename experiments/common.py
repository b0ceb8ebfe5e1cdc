"""Shared pieces of the experiment scripts: the paper's reference numbers, the ``--smoke`` setup (tiny
synthetic dataset and models, ``pomp_jax.eval.smoke``), hardware description, JSON output and a timing
loop. Import as ``from common import ...`` (the scripts put experiments/ on sys.path)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
RESULTS = REPO / "experiments" / "results"
# batched MJX froze on a CPU without this flag (docs/usage.md); set before any script imports JAX
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

from pomp_jax.provenance import code_state  # noqa: E402

# POMP paper (Tables 1-2), as printed. Runtime in ms (RTX 3090, PyTorch/ONNX), parameter counts as strings.
PAPER = {
    "table1": {
        "PFNN": {"fmd": 10.25, "foot_skating": 0.03, "runtime_ms": 7.55, "n_params": "2.39M"},
        "POMP-MoE": {"fmd": 1.42, "foot_skating": 0.08, "runtime_ms": 42.42, "n_params": "22.45M"},
        "POMP": {"fmd": 0.92, "foot_skating": 0.01, "runtime_ms": 42.42, "n_params": "22.45M"},
        "POMP (100STYLE)": {"fmd": 1.02, "foot_skating": 0.06, "runtime_ms": 51.31, "n_params": "55.46M",
                            "styles": "100"},
    },
    "table2": {"PFNN": {"penetration": 0.144}, "POMP w/o DM": {"penetration": 0.127}, "POMP": {"penetration": 0.0}},
    "table3": {"POMP train": {"success_rate": 1.0, "mpjpe_mm": 21.5},
               "POMP test": {"success_rate": 1.0, "mpjpe_mm": 29.8}},
}
MODEL_NAMES = {"pfnn": "PFNN", "pomp-moe": "POMP-MoE", "pomp": "POMP"}


def add_common_arguments(ap: argparse.ArgumentParser, name: str) -> None:
    """--smoke, --smoke-epochs, --work, --out, --figure (defaults under experiments/results/)."""
    ap.add_argument("--smoke", action="store_true",
                    help="tiny synthetic dataset and tiny (untrained by default) models: checks the pipeline, "
                         "seconds to a minute; the numbers mean nothing")
    ap.add_argument("--smoke-epochs", type=int, default=0, help="train the smoke models this many epochs")
    ap.add_argument("--work", default=None, help="folder for the smoke dataset and models (default: a temp dir)")
    ap.add_argument("--out", default=None, help=f"JSON (default experiments/results/{name}.json; smoke: in --work)")
    ap.add_argument("--figure", default=None, help="PNG (default next to the JSON)")


def output_paths(args: argparse.Namespace, name: str) -> tuple[Path, Path]:
    """(json, png) paths from --out / --figure / --work / --smoke."""
    if args.out:
        out = Path(args.out)
    elif args.smoke:
        out = Path(work_dir(args)) / f"{name}.json"
    else:
        out = RESULTS / f"{name}.json"
    fig = Path(args.figure) if args.figure else out.with_suffix(".png")
    return out, fig


def work_dir(args: argparse.Namespace) -> str:
    if args.work is None:
        args.work = tempfile.mkdtemp(prefix="pomp-smoke-")
    return args.work


def smoke_setup(args: argparse.Namespace, models=("pomp", "pomp-moe", "pfnn"), encoder: bool = True):
    """(dataset, {model: checkpoint}, FMD encoder path or None) of the smoke run in ``--work``."""
    from pomp_jax.eval.smoke import smoke_dataset, smoke_encoder, smoke_models

    work = Path(work_dir(args))
    ds = smoke_dataset(work)
    paths = smoke_models(ds, work / "models", models, epochs=args.smoke_epochs)
    enc = smoke_encoder(ds, work / "models" / "fmd_encoder.npz") if encoder else None
    return ds, paths, enc


def tiny_smoke_model(folder: Path) -> Path:
    """A tiny UNTRAINED model folder (``bundle.write_random_bundle`` on the synthetic humanoid at centimetre
    scale, 30 fps, walk / run labels) for the scripts' ``--smoke`` runs of ``pomp demo``."""
    from pomp_jax.bundle import write_random_bundle
    from pomp_jax.motion.synthetic import synthetic_skeleton

    sk = synthetic_skeleton()
    sk = sk.replace(offsets=sk.offsets * 0.01, end_sites=tuple((p, tuple(x * 0.01 for x in o)) for p, o in sk.end_sites))
    return write_random_bundle(folder, sk, fps=30.0, phase_channels=2, trajectory_samples=7, pae_window_seconds=1.0,
                               n_gait=2, vocab={"content": ["run", "walk"]},
                               kinematic_changes=dict(n_experts=2, gate_hidden=(8,), expert_hidden=16, d_w=16,
                                                      den_hidden=16, time_dim=8, n_diffusion=50))


def hardware() -> dict[str, Any]:
    """CPU model, core count, JAX version and device kind."""
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "jax": jax.__version__,
            "device": str(jax.devices()[0].device_kind), "python": platform.python_version()}


def run_record(args: argparse.Namespace, argv: list[str] | None, script: str) -> dict[str, Any]:
    """Provenance of a run: command line, smoke flag, hardware, date, code commit."""
    cmd = " ".join([".venv/bin/python", f"experiments/{script}"] + list(sys.argv[1:] if argv is None else argv))
    return {"command": cmd, "smoke": bool(getattr(args, "smoke", False)), "hardware": hardware(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "code": code_state()}


def write_json(res: Any, path: str | Path | None, echo: bool = True) -> str:
    """The shared tail of the scripts: indented JSON, printed (``echo``) and written to ``path``."""
    text = json.dumps(res, indent=1, default=float)
    if echo:
        print(text)
    if path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)                       # atomic: an interrupted run leaves the old file whole
    return text


def body_error_mm(model, qpos, body_ids, ref) -> float:
    """Mean distance (mm) of the MuJoCo bodies ``body_ids`` of ``model`` at qpos (F, nq) from ``ref`` (F, K, 3), the
    same bodies' reference positions in canonical world axes (``sim.character.C2M``)."""
    import mujoco
    import numpy as np

    from pomp_jax.sim.character import C2M
    d = mujoco.MjData(model)
    errs = []
    for q, r in zip(qpos, ref):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        errs.append(np.linalg.norm(d.xpos[body_ids] @ C2M - r, axis=-1).mean())
    return float(1000 * np.mean(errs))


def time_calls(f: Callable[[], Any], repeats: int) -> tuple[float, float]:
    """(first call seconds, incl. compilation; median seconds of the next ``repeats`` calls), each call
    ended by ``jax.block_until_ready``."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(f())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t)
    return first, statistics.median(ts) if ts else float("nan")


def training_step(step: Callable, params: Any, state: Any) -> Callable[[], Any]:
    """A thunk for ``time_calls`` that runs ``step(params, state, key) -> (params, state, loss)`` on the
    carried state, a new key per call, and returns the loss."""
    import jax

    carry = {"p": params, "s": state, "i": 0}

    def one():
        carry["p"], carry["s"], loss = step(carry["p"], carry["s"], jax.random.PRNGKey(carry["i"]))
        carry["i"] += 1
        return loss
    return one


def dataset_and_checkpoints(args: argparse.Namespace, models) -> tuple[Any, dict[str, Path], Path | None]:
    """Real run: the prepared dataset, checkpoints (--checkpoints NAME=PATH, else DATASET/models/<m>-small.npz)
    and the FMD encoder (--fmd-encoder, else DATASET/models/fmd_encoder.npz when present)."""
    from pomp_jax.errors import PompInputError
    from pomp_jax.motion.dataset import PreparedDataset

    if not args.dataset:
        raise PompInputError("give a prepared DATASET (or --smoke)", field="dataset")
    ds = PreparedDataset(args.dataset)
    given = dict(kv.split("=", 1) for kv in (args.checkpoints or []))
    paths = {}
    for m in models:
        p = Path(given.get(m, ds.path / "models" / f"{m}-small.npz"))
        if not p.exists():
            raise PompInputError(f"no checkpoint for {m} (train it with `pomp train DATASET --model {m}` or pass "
                                 f"--checkpoints {m}=PATH)", path=p)
        paths[m] = p
    enc = Path(args.fmd_encoder) if getattr(args, "fmd_encoder", None) else ds.path / "models" / "fmd_encoder.npz"
    return ds, paths, enc if enc.exists() else None


def add_real_arguments(ap: argparse.ArgumentParser, fmd: bool = True) -> None:
    """DATASET, --checkpoints, --fmd-encoder, --split, --characters, --frames, --seed."""
    ap.add_argument("dataset", nargs="?", default=None, help="prepared dataset (not needed with --smoke)")
    ap.add_argument("--checkpoints", nargs="*", default=None, metavar="MODEL=PATH",
                    help="e.g. pfnn=runs/x/pfnn.npz (default DATASET/models/<model>-small.npz)")
    if fmd:
        ap.add_argument("--fmd-encoder", default=None, help="default DATASET/models/fmd_encoder.npz")
    ap.add_argument("--split", default="test")
    ap.add_argument("--characters", type=int, default=None, help="clips evaluated (default: all of the split)")
    ap.add_argument("--frames", type=int, default=None, help="frames per character")
    ap.add_argument("--seed", type=int, default=0)

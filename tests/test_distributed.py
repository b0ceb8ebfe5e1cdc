"""Training across processes: who the coordinator is (options, JAX's and SLURM's variables), two processes on
CPU (gloo, 127.0.0.1) matching one, a run killed mid-way resuming from process 0's checkpoint, and `pomp train`
on two processes."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pomp_jax import checkpoint
from pomp_jax.distributed import first_host, resolve
from pomp_jax.errors import PompInputError

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------------------
# resolving the run


def test_single_process_without_options_or_cluster_variables():
    assert resolve(environ={}) is None
    assert resolve(num_processes=1, environ={"JAX_NUM_PROCESSES": "4"}) is None       # the option wins


def test_options_win_over_jax_variables_which_win_over_slurm():
    slurm = {"SLURM_JOB_ID": "4097", "SLURM_STEP_NODELIST": "gpu[017-020,031]", "SLURM_PROCID": "3",
             "SLURM_NTASKS": "9", "SLURM_STEP_NUM_TASKS": "5"}
    c = resolve(environ=slurm)
    assert (c.coordinator, c.num_processes, c.process_id) == ("gpu017:61441", 5, 3)   # 61440 + 4097 % 4096
    assert c.sources == ("SLURM", "SLURM", "SLURM")
    c = resolve(environ={**slurm, "JAX_COORDINATOR_PORT": "7000", "JAX_PROCESS_ID": "1"})
    assert (c.coordinator, c.process_id, c.sources[2]) == ("gpu017:7000", 1, "JAX_PROCESS_ID")
    env = {**slurm, "JAX_COORDINATOR_ADDRESS": "head:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    c = resolve(environ=env)
    assert (c.coordinator, c.num_processes, c.process_id) == ("head:1234", 2, 1)
    c = resolve("10.0.0.1:99", 3, 2, environ=env)
    assert (c.coordinator, c.num_processes, c.process_id) == ("10.0.0.1:99", 3, 2)
    assert c.sources == ("--coordinator", "--num-processes", "--process-id")
    # the batch script itself (no srun step: no SLURM_STEP_NODELIST) is a single process
    assert resolve(environ={k: v for k, v in slurm.items() if k != "SLURM_STEP_NODELIST"}) is None


def test_slurm_node_lists():
    assert first_host("node001") == "node001"
    assert first_host("node001,host2") == "node001"
    assert first_host("node[001-015],host2") == "node001"
    assert first_host("node[007,009-015]") == "node007"


@pytest.mark.parametrize("kw, field", [({"num_processes": 2, "process_id": 0}, "--coordinator"),
                                       ({"coordinator": "h:1", "num_processes": 2}, "--process-id"),
                                       ({"coordinator": "h:1", "num_processes": 2, "process_id": 2}, "--process-id"),
                                       ({"coordinator": "h", "num_processes": 2, "process_id": 1}, "--coordinator"),
                                       ({"process_id": 1}, "--num-processes")])
def test_incomplete_runs_are_named(kw, field):
    with pytest.raises(PompInputError) as e:
        resolve(environ={}, **kw)
    assert e.value.field == field


# ---------------------------------------------------------------------------------------------------------
# processes on this machine

_CLUSTER_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID", "JAX_COORDINATOR_PORT",
                 "JAX_LOCAL_DEVICE_IDS")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_") and k not in _CLUSTER_VARS}
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f)
    return dict(env, JAX_PLATFORMS="cpu", XLA_FLAGS=flags, PYTHONPATH=str(REPO), **extra)


def _tail(path: Path, n: int = 3000) -> str:
    return path.read_text(errors="replace")[-n:] if path.exists() else ""


def _run(commands: list[list[str]], tmp: Path, tag: str, timeout: float = 90, envs: dict[int, dict] | None = None,
         killed: dict[int, tuple[int, ...]] | None = None) -> list[str]:
    """Run the commands at once (``envs`` {i: environment}, default ``_env()``); their stdouts. Fails, with the
    child's stderr, when one exits non-zero or they outlive ``timeout``. ``killed`` {i: partners}: command i is to die by SIGKILL, and its partners (then left
    waiting on it) are killed when it has."""
    killed = killed or {}
    procs, outs, errs = [], [], []
    try:
        for i, cmd in enumerate(commands):
            outs.append(tmp / f"{tag}-{i}.out")
            errs.append(tmp / f"{tag}-{i}.err")
            with open(outs[i], "w") as o, open(errs[i], "w") as e:
                env = (envs or {}).get(i) or _env()
                procs.append(subprocess.Popen(cmd, stdout=o, stderr=e, env=env, cwd=REPO))
        expected = {j for i in killed for j in killed[i]}
        deadline = time.monotonic() + timeout
        while any(p.poll() is None for p in procs):
            for i, p in enumerate(procs):
                rc = p.poll()
                if rc is None or rc == 0 or (i in expected and rc == -signal.SIGKILL):
                    continue
                if i in killed and rc == -signal.SIGKILL:
                    for j in killed[i]:
                        if procs[j].poll() is None:
                            procs[j].kill()
                            procs[j].wait(10)
                    continue
                pytest.fail(f"{tag}: process {i} exited with {rc}:\n{_tail(errs[i])}")
            if time.monotonic() > deadline:
                pytest.fail(f"{tag}: still running after {timeout} s:\n" +
                            "\n".join(f"--- process {i}:\n{_tail(e)}" for i, e in enumerate(errs)))
            time.sleep(0.1)
        for i, p in enumerate(procs):
            ok = p.returncode == 0 or (p.returncode == -signal.SIGKILL and (i in killed or i in expected))
            if not ok:
                pytest.fail(f"{tag}: process {i} exited with {p.returncode}:\n{_tail(errs[i])}")
            if i in killed and p.returncode == 0:
                pytest.fail(f"{tag}: process {i} was to be killed but finished")
        return [o.read_text() for o in outs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)


# A tiny MLP with dropout through training.fit; process KILL_ID kills itself (SIGKILL) when it reads its
# KILL_AT-th batch. Prints the history and the final parameters as JSON.
_FIT_CHILD = r"""
import json, os, signal, sys
import numpy as np, jax, jax.numpy as jnp
from pomp_jax import distributed, nn
from pomp_jax.optim import OptimConfig
from pomp_jax.training import BatchSource, TrainConfig, fit

port, n, k, ckpt = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
distributed.initialize(distributed.resolve(f"127.0.0.1:{port}", n, k))
rng = np.random.default_rng(0)
x = rng.normal(size=(64, 4)).astype(np.float32)
y = (x @ rng.normal(size=(4, 2)) + 0.5).astype(np.float32)

class Source(BatchSource):
    reads = 0
    def __len__(self):
        return 64
    def take(self, idx):
        Source.reads += 1
        if Source.reads == int(os.environ.get("KILL_AT", 0)) and k == int(os.environ.get("KILL_ID", -1)):
            os.kill(os.getpid(), signal.SIGKILL)
        return {"x": x[idx], "y": y[idx]}

def loss(p, b, key):
    l = jnp.mean((nn.mlp(p, b["x"], key=key, dropout_rate=0.1, train=True) - b["y"]) ** 2)
    return l, {"mse": l}

def ev(p, b):
    return jnp.mean((nn.mlp(p, b["x"]) - b["y"]) ** 2)

cfg = TrainConfig(epochs=3, batch_size=16, optim=OptimConfig(lr=1e-2, first_period_epochs=2),
                  checkpoint_every_steps=3, progress=False)
res = fit(loss, nn.mlp_init(jax.random.PRNGKey(1), [4, 16, 2]), Source(), cfg,
          val_data={"x": x[:9], "y": y[:9]}, eval_fn=ev, checkpoint_path=ckpt if ckpt != "-" else None)
print(json.dumps({"processes": jax.process_count(), "devices": jax.device_count(), "step": res.global_step,
                  "history": [[h["train_loss"], h["val_loss"]] for h in res.history],
                  "params": [np.asarray(a).tolist() for a in jax.tree_util.tree_leaves(res.params)]}))
"""


def _fit_commands(script: Path, n: int, ckpt: Path) -> list[list[str]]:
    port = _free_port() if n > 1 else 0
    return [[sys.executable, str(script), str(port), str(n), str(k), str(ckpt)] for k in range(n)]


def _last_json(text: str) -> str:
    """The last line of a child's stdout that is a JSON object (gloo prints its connections there too)."""
    return next((line for line in reversed(text.splitlines()) if line.startswith("{")), "")


def _params(run: dict) -> list[np.ndarray]:
    return [np.asarray(a, np.float32) for a in run["params"]]


@pytest.mark.slow
def test_two_processes_match_one_and_resume_after_a_kill(tmp_path):
    """1 process vs 2 (gloo on 127.0.0.1): the same 12 steps of a global batch of 16 (8 read by each process),
    the same validation (9 samples: replicated), within float rounding of the gradient's all-reduce: losses
    rtol 1e-5, parameters atol 1e-5 (lr 1e-2; measured differences ~1e-7). Process 1 then dies (SIGKILL) while
    reading its 10th batch; a new pair of processes resumes from the checkpoint process 0 wrote and ends with
    exactly the parameters of the run that was never interrupted."""
    script = tmp_path / "fit_child.py"
    script.write_text(_FIT_CHILD)
    ck = tmp_path / "killed.npz"
    cmds = (_fit_commands(script, 1, tmp_path / "one.npz") + _fit_commands(script, 2, tmp_path / "two.npz")
            + _fit_commands(script, 2, ck))                       # the three runs at once: 5 processes
    outs = _run(cmds, tmp_path, "first", envs={4: _env(KILL_AT="10", KILL_ID="1")}, killed={4: (3,)})
    one, two, two_b = (json.loads(_last_json(o)) for o in outs[:3])
    assert (one["processes"], two["processes"], two["devices"]) == (1, 2, 2)
    assert one["step"] == two["step"] == 12
    assert two["params"] == two_b["params"]                           # every process holds the same model
    np.testing.assert_allclose(np.array(two["history"]), np.array(one["history"]), rtol=1e-5)
    for a, b in zip(_params(two), _params(one)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
    assert checkpoint.load_meta(tmp_path / "two.npz")["global_step"] == 12

    assert not _last_json(outs[3]) and not _last_json(outs[4])      # the killed run never finished
    step = checkpoint.load_meta(ck)["global_step"]
    assert 0 < step < 12, step                                       # process 0's last checkpoint, whole
    resumed = [json.loads(_last_json(o)) for o in _run(_fit_commands(script, 2, ck), tmp_path, "resumed")]
    assert [r["step"] for r in resumed] == [12, 12]
    assert resumed[0]["history"] == two["history"]
    for a, b in zip(_params(resumed[0]), _params(two)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_pomp_train_on_two_processes_equals_one(tmp_path):
    """`pomp train --coordinator --num-processes --process-id` (PFNN, 2 epochs x 2 steps of 30 frames) on two
    processes writes one checkpoint, equal to the single-process one within float rounding (atol 1e-5)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_kinematic_data import make_dataset, pick_names

    ds = make_dataset(tmp_path / "data", pick_names(2, 1), seconds=2.5, channels=5)
    common = [sys.executable, "-m", "pomp_jax.cli", "train", str(ds.path), "--model", "pfnn", "--epochs", "2",
              "--batch-size", "30", "--no-progress"]
    port = _free_port()
    cmds = [common + ["--out", str(tmp_path / "one.npz")]]
    cmds += [common + ["--out", str(tmp_path / "two.npz"), "--coordinator", f"127.0.0.1:{port}",
                       "--num-processes", "2", "--process-id", str(k)] for k in (0, 1)]
    outs = _run(cmds, tmp_path, "train", timeout=120)
    assert "saved" in outs[1]
    assert not [line for line in outs[2].splitlines() if not line.startswith("[Gloo]")]   # process 0 alone reports
    with np.load(tmp_path / "one.npz") as a, np.load(tmp_path / "two.npz") as b:
        assert a.files == b.files
        for k in a.files:
            if k != "__meta__":
                np.testing.assert_allclose(b[k], a[k], rtol=0, atol=1e-5, err_msg=k)
    ma, mb = checkpoint.load_meta(tmp_path / "one.npz"), checkpoint.load_meta(tmp_path / "two.npz")
    assert ma["global_step"] == mb["global_step"] == 4
    np.testing.assert_allclose([h["train_loss"] for h in mb["history"]], [h["train_loss"] for h in ma["history"]],
                               rtol=1e-5)

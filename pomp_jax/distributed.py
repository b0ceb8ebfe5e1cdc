"""Joining a multi-host JAX run: who the coordinator is, how many processes, which one this is.

``resolve(coordinator, num_processes, process_id, environ)`` settles each of the three values separately, the
first that is given winning:

1. the argument (``pomp train --coordinator HOST:PORT --num-processes N --process-id K``);
2. JAX's variables ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``;
3. SLURM, inside an ``srun`` step (``SLURM_JOB_ID`` and ``SLURM_STEP_NODELIST`` set): ``SLURM_PROCID``,
   ``SLURM_STEP_NUM_TASKS`` (else ``SLURM_NTASKS``), and the step's first node as coordinator, on port
   ``JAX_COORDINATOR_PORT`` or, as JAX picks it, ``61440 + SLURM_JOB_ID % 4096``.

One process (nothing given, or N = 1) is a plain local run: ``initialize`` then does nothing, so
``--num-processes 1`` runs alone inside a SLURM step. On CPUs the processes talk through gloo (JAX's default
CPU collectives). Devices per process: all visible ones, except that JAX limits a SLURM task to the GPU of its
``SLURM_LOCALID`` (one GPU per task) unless ``JAX_LOCAL_DEVICE_IDS`` says otherwise.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Mapping

import jax
from jax.experimental import multihost_utils

from pomp_jax.errors import PompInputError

__all__ = ["Cluster", "resolve", "first_host", "initialize", "is_writer", "barrier"]


@dataclass(frozen=True)
class Cluster:
    """A resolved multi-process run; ``sources`` names where each value came from."""

    coordinator: str
    num_processes: int
    process_id: int
    sources: tuple[str, str, str]


def first_host(nodelist: str) -> str:
    """The first host of a SLURM node list: ``node[003-007,9],gpu1`` -> ``node003``, ``a,b`` -> ``a``."""
    m = re.match(r"([^,\[]+)(?:\[([^\]]*)\])?", nodelist.strip())
    if not m:
        raise PompInputError(f"cannot read a host from the SLURM node list {nodelist!r}", field="SLURM_STEP_NODELIST")
    prefix, ranges = m.group(1), m.group(2)
    if ranges is None:
        return prefix
    return prefix + re.split(r"[,-]", ranges)[0]


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise PompInputError(f"expected an integer, got {text!r}", field=what) from None


def _slurm(environ: Mapping[str, str]) -> dict[str, str | int]:
    if not ("SLURM_JOB_ID" in environ and "SLURM_STEP_NODELIST" in environ and "SLURM_PROCID" in environ):
        return {}
    tasks = environ.get("SLURM_STEP_NUM_TASKS", environ.get("SLURM_NTASKS"))
    port = environ.get("JAX_COORDINATOR_PORT") or str(61440 + _int(environ["SLURM_JOB_ID"], "SLURM_JOB_ID") % 4096)
    out: dict[str, str | int] = {"coordinator": f"{first_host(environ['SLURM_STEP_NODELIST'])}:{port}",
                                 "process_id": _int(environ["SLURM_PROCID"], "SLURM_PROCID")}
    if tasks is not None:
        out["num_processes"] = _int(tasks, "SLURM_STEP_NUM_TASKS")
    return out


_FIELDS = (("coordinator", "--coordinator", "JAX_COORDINATOR_ADDRESS"),
           ("num_processes", "--num-processes", "JAX_NUM_PROCESSES"),
           ("process_id", "--process-id", "JAX_PROCESS_ID"))


def resolve(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
            environ: Mapping[str, str] | None = None) -> Cluster | None:
    """The run this process belongs to (module doc for the order), or None for a single process."""
    env = os.environ if environ is None else environ
    given = {"coordinator": coordinator, "num_processes": num_processes, "process_id": process_id}
    slurm = _slurm(env)
    values: dict = {}
    sources = []
    for key, option, var in _FIELDS:
        text = env.get(var) or None
        from_jax = text if text is None or key == "coordinator" else _int(text, var)
        for src, value in ((option, given[key]), (var, from_jax), ("SLURM", slurm.get(key))):
            if value is not None:
                values[key] = value
                sources.append(src)
                break
        else:
            values[key] = None
            sources.append("")
    n = values["num_processes"]
    if n is None or n == 1:
        if n is None and values["process_id"] not in (None, 0):
            raise PompInputError("a process id was given without the number of processes", field="--num-processes")
        return None
    if n < 1:
        raise PompInputError(f"the number of processes must be >= 1, got {n}", field="--num-processes")
    if values["process_id"] is None or values["coordinator"] is None:
        missing = [o for o, k in (("--process-id", "process_id"), ("--coordinator", "coordinator"))
                   if values[k] is None]
        raise PompInputError(f"{n} processes, but no {' and no '.join(missing)} (options, JAX_* or SLURM "
                             "variables)", field=missing[0])
    if not 0 <= values["process_id"] < n:
        raise PompInputError(f"process id {values['process_id']} is not in 0..{n - 1}", field="--process-id")
    if not re.fullmatch(r".+:\d+", str(values["coordinator"])):
        raise PompInputError(f"expected HOST:PORT, got {values['coordinator']!r}", field="--coordinator")
    return Cluster(str(values["coordinator"]), int(n), int(values["process_id"]), tuple(sources))


def initialize(cluster: Cluster | None, timeout_s: int = 300) -> None:
    """``jax.distributed.initialize`` for ``cluster`` (before any other JAX work); nothing for None."""
    if cluster is None:
        return
    jax.distributed.initialize(coordinator_address=cluster.coordinator, num_processes=cluster.num_processes,
                               process_id=cluster.process_id, initialization_timeout=timeout_s)


def is_writer() -> bool:
    """Whether this process writes the shared files (checkpoints): process 0."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Wait until every process got here (no-op for one process), e.g. after process 0 wrote a checkpoint."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)

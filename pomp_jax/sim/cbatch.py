"""Batched C MuJoCo: every character's physics of a frame in one call (``runner.CRunner`` with ``threads``).

Per frame, each worker thread takes a contiguous share of the B characters (``cmujoco.CSim`` engines, one
``MjData`` each) and runs, for its share: the set points (``CSim.begin_frame``), then per physics substep the
controller's law for the whole share at once (``pd_batch.batch_torques``, (b, nv), the arithmetic ``CSim``
uses for one character) and ``mj_step`` of each character (``CSim.substep``; MuJoCo releases the GIL inside
``mj_step``, so the threads step in parallel), then the frame's impulses and wrench (``CSim.end_frame``) and
the fault check. ``tests/test_cbatch.py``: the batched frames equal the per-character ones bitwise.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pomp_jax.sim.cmujoco import CSim
from pomp_jax.sim.faults import FaultConfig
from pomp_jax.sim.pd_batch import batch_torques


def _numpy(tree):
    return None if tree is None else type(tree)(*(np.asarray(a) for a in tree))


def _item(tree, i: int):
    return None if tree is None else type(tree)(*(a[i] for a in tree))


class CBatch:
    """Steps the engines ``sims`` (one model, one controller) a frame at a time on ``threads`` worker threads
    (1: in the calling thread)."""

    def __init__(self, sims: tuple[CSim, ...], threads: int | None = None):
        self.sims = sims
        self.threads = max(1, min(len(sims), (os.cpu_count() or 1) if threads is None else threads))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        bounds = np.linspace(0, len(sims), self.threads + 1).round().astype(int)
        self.shares = [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _frame(self, share: np.ndarray, target_qpos, pushes, pull, root_scale, track_velocity,
               faults: FaultConfig | None, imps: np.ndarray, failed: np.ndarray) -> None:
        sims = [self.sims[i] for i in share]
        ctrl = sims[0].controller
        saved = [s.save_state() for s in sims] if faults is not None else None
        starts = [s.begin_frame(target_qpos[i], _item(pushes, i), _item(pull, i), track_velocity)
                  for s, i in zip(sims, share)]
        tqs = np.stack([st[0] for st in starts], 1)                                 # (K, b, nq)
        tv = None if starts[0][1] is None else np.stack([st[1] for st in starts])
        scales = [st[2] for st in starts]
        dof = None if all(d is None for d in scales) else np.stack(
            [np.ones(ctrl.pm.nv) if d is None else d for d in scales])
        rs = np.ones(len(share)) if root_scale is None else np.asarray(root_scale, np.float64)[share]
        for k in range(ctrl.substeps):
            q = np.stack([s.data.qpos for s in sims])
            v = np.stack([s.data.qvel for s in sims])
            tau = batch_torques(ctrl, q, v, tqs[k], tv, rs, dof)
            for s, t in zip(sims, tau):
                s.substep(k, t)
        for j, (s, i) in enumerate(zip(sims, share)):
            imp = s.end_frame()
            if faults is None:
                bad = not (np.all(np.isfinite(s.data.qpos)) and np.all(np.isfinite(s.data.qvel)))
            else:
                imp, bad = s.check_state(saved[j], imp, faults)
            imps[i], failed[i] = imp, bad

    def step_qpos(self, target_qpos: np.ndarray, pushes=None, pull=None, root_scale=None,
                  track_velocity: str | None = None, faults: FaultConfig | None = FaultConfig()
                  ) -> tuple[np.ndarray, np.ndarray]:
        """One frame of every engine toward target qpos (B, nq) (batched pushes / pull, root_scale (B,));
        returns (impulses (B, C, 3), failed (B,)), as ``CSim.guarded_step_qpos`` per character (``faults``
        None: ``CSim.step_qpos``, failed = non-finite state)."""
        b = len(self.sims)
        imps = np.zeros((b, len(self.sims[0].meta.collider_geoms), 3))
        failed = np.zeros(b, bool)
        args = (np.asarray(target_qpos, np.float64), _numpy(pushes), _numpy(pull), root_scale, track_velocity,
                faults, imps, failed)
        if self._pool is None:
            self._frame(self.shares[0], *args)
        else:
            for f in [self._pool.submit(self._frame, sh, *args) for sh in self.shares]:
                f.result()
        return imps, failed


__all__ = ["CBatch"]

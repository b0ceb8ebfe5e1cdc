"""Batched C MuJoCo: every character's physics of a frame in one call (``runner.CRunner`` with ``threads``).

Per frame, each worker thread takes a contiguous share of the B characters (``cmujoco.CSim`` engines, one
``MjData`` each) and runs, for its share: the set points (``CSim.begin_frame``), then per physics substep the
controller's law for the whole share at once (``batch_torques``: the PD of paper eq. 1 + the bounded root
residual of ``controller.Controller.torques_np``, vectorised over the characters, (B, nv)) and ``mj_step`` of
each character (``CSim.substep``; MuJoCo releases the GIL inside ``mj_step``, so the threads step in parallel),
then the frame's impulses and wrench (``CSim.end_frame``) and the fault check. ``tests/test_twins.py`` pins
``batch_torques`` to ``torques_np``; ``tests/test_realtime.py`` the batched frames to the per-character ones.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pomp_jax.sim.cmujoco import CSim
from pomp_jax.sim.controller import Controller
from pomp_jax.sim.faults import FaultConfig


def sub_quat(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """MuJoCo's ``mju_subQuat`` over leading axes: res (..., 3) with qb * exp(res) = qa, i.e. the axis-angle
    of conj(qb) qa (angle wrapped to (-pi, pi]); qa, qb (..., 4) unit quaternions (w, x, y, z)."""
    bw, bv = qb[..., :1], -qb[..., 1:]
    aw, av = qa[..., :1], qa[..., 1:]
    w = bw * aw - np.sum(bv * av, -1, keepdims=True)
    v = bw * av + aw * bv + np.cross(bv, av)
    s = np.sqrt(np.sum(v * v, -1, keepdims=True))
    angle = 2.0 * np.arctan2(s, w)
    angle = np.where(angle > np.pi, angle - 2.0 * np.pi, angle)
    return np.where(s < 1e-15, 0.0, v * (angle / np.where(s < 1e-15, 1.0, s)))


def _clip_norm(v: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Rows of v (B, 3) scaled down to norm ``limit`` (B,) where longer."""
    n = np.sqrt(np.sum(v * v, -1))
    return v * np.where(n > limit, limit / np.where(n > 0, n, 1.0), 1.0)[:, None]


def batch_torques(ctrl: Controller, qpos: np.ndarray, qvel: np.ndarray, target_qpos: np.ndarray,
                  target_qvel: np.ndarray | None = None, root_scale: np.ndarray | None = None,
                  dof_scale: np.ndarray | None = None) -> np.ndarray:
    """``Controller.torques_np`` for B characters at once: qpos / target (B, nq), qvel / target_qvel (B, nv),
    root_scale (B,), dof_scale (B, nv) -> generalised forces (B, nv) in MuJoCo's dof frames (float64)."""
    cfg, pm = ctrl.pd, ctrl.pm
    b = qpos.shape[0]
    rs = np.ones(b) if root_scale is None else np.asarray(root_scale, np.float64)
    dv = qvel if target_qvel is None else qvel - target_qvel
    qfrc = np.zeros((b, pm.nv))
    if len(pm.ball):
        qi, di = ctrl.qi, ctrl.di                                   # (nball, 4), (nball, 3)
        kp = np.asarray(ctrl.kp, np.float64)[di]
        kd = np.asarray(ctrl.kd, np.float64)[di]
        tau = kp * sub_quat(target_qpos[:, qi], qpos[:, qi])        # (B, nball, 3)
        if not cfg.damping_in_model:
            tau = tau - kd * qvel[:, di]
        if target_qvel is not None:
            tau = tau + kd * target_qvel[:, di]
        if dof_scale is not None:
            tau = tau * dof_scale[:, di]
        qfrc[:, di.reshape(-1)] = tau.reshape(b, -1)
    if cfg.root_force_limit > 0:
        f = cfg.root_kp_pos * (target_qpos[:, 0:3] - qpos[:, 0:3]) - cfg.root_kd_pos * dv[:, 0:3]
        qfrc[:, 0:3] = _clip_norm(f, cfg.root_force_limit * rs)
    if cfg.root_torque_limit > 0:
        e = sub_quat(target_qpos[:, 3:7], qpos[:, 3:7])
        qfrc[:, 3:6] = _clip_norm(cfg.root_kp_rot * e - cfg.root_kd_rot * dv[:, 3:6], cfg.root_torque_limit * rs)
    return qfrc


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


__all__ = ["sub_quat", "batch_torques", "CBatch"]

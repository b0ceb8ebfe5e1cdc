"""Can the sampling MPC (``pomp_jax.sim.mpc``) hold the character up in the CLOSED loop at root bound 0 (issue 19)?

The replay's MPC knows the whole reference in advance; the closed loop (``realtime.HostLoop``) knows one target
pose per frame. This runs the shipped default model (``pomp demo``'s) on flat ground along the demo path, no
push, with the residual root bound at 0 (``Bundle.root_bound = 0``: the PD's root rows are 0), in arms:

* ``pd``: the package's ``HostLoop`` as ``pomp demo`` runs it (C MuJoCo, the PD; expected to fall);
  ``pd-bound1`` the same at the default bound 1 (the assist on: a reference for the loop's tracking error only);
* ``mpc-hold`` / ``mpc-velocity`` / ``mpc-root``: the same ``HostLoop`` (kinematic stage, start ramp, set-point
  lift, feedback stage), with the runner's frame replaced by the package's ``SamplingMPC`` planning every frame
  from the character's state against a horizon made of what the loop has: row 0 is the frame about to be stepped
  (the set points from the previous target to the current one, velocity v = their difference / dt), rows
  1..H-1 the current target held (``hold``, v* = 0), extrapolated with v (``velocity``: every dof) or with the
  root's horizontal and angular velocity only (``root``: joints held). The plan's first frame is applied
  (``SamplingMPC.apply`` on the spring model, the package PD with its kp as joint stiffness); the simulated state
  is written back into the runner's ``CSim`` so the loop's feedback and ramp read it;
* ``mpc-lookahead``: rows 1..H-1 the loop's own network stages run H frames ahead on a copy of the state each
  frame (``LookaheadLoop``), then discarded; ``mpc-buffer``: the network stages commit to their targets H frames
  ahead (``BufferedLoop``), so the horizon is the future that will come, at the price of no feedback from the
  simulator into the network; ``mpc-predicted``: the same, with the network's feedback for the frame it
  commits to last taken from the MPC's best rollout at the horizon's end (``SamplingMPC.predicted``: the
  simulated pose and contact impulses H frames ahead, a physical state as in the loop).

Reported per arm (``--out`` JSON): falls (root below half its standing height, ``outputs.rollout_metrics``) and
the first fall frame, MPJPE of the simulated joints against the kinematic target (mm), progress along the path
(``outputs.path_following``), the external wrench on the root (``wrench.RootWrench``, must be exactly 0), ms per
frame (median / mean), the horizontal gap between the target's root and the simulated root every 0.5 s
(``root_gap_m_at``), and per-second traces (root height, MPJPE, the MPC's chosen cost vs the plain PD's,
horizons that fail).

    nice -n 5 .venv/bin/python experiments/closed_loop_mpc.py --frames 180
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pomp_jax.bundle import load_bundle
from pomp_jax.demo import DEFAULT_MODEL, DEFAULT_PATH, DemoOptions, demo_controls
from pomp_jax.eval.generators import mask_impulse_inputs
from pomp_jax.provenance import code_state
from pomp_jax.outputs import path_following, rollout_metrics, world_positions
from pomp_jax.realtime import HostLoop
from pomp_jax.realtime_mpc import BufferedLoop, chain_models, ramped_qpos
from pomp_jax.sim.character import C2M
from pomp_jax.sim.controller import SetPoint
from pomp_jax.sim.mpc import MPCConfig, plant_pd
from pomp_jax.sim.mpc_runner import MPCRunner
from pomp_jax.sim.perturb import impulse
from pomp_jax.sim.pose import Pose, qpos_to_poses_np
from pomp_jax.sim.runner import CState
from pomp_jax.sim.wrench import Wrench

REFERENCES = ("hold", "velocity", "root", "lookahead", "buffer", "predicted")


class LookaheadLoop(HostLoop):
    """``HostLoop`` whose each ``step`` first predicts the next ``horizon`` targets with the loop's own network
    stages (``HostLoop.network_step``: kinematic stage, the target fed back as if tracked exactly, on a copy of
    the state, the demo's controls of those frames) and leaves them, as qpos (H, nq), in ``runner.future``
    (the ``lookahead`` reference), the start ramp applied to the frames it covers (blended from the current
    simulated pose)."""

    def __init__(self, models, controls, horizon: int, chain_phase: str = "module"):
        super().__init__(models, 1)
        self.controls, self.horizon = jax.device_get(controls), int(horizon)
        self.chain_phase = chain_phase
        self._chain_models = chain_models(self._stage_models, chain_phase)

    def step(self, state, controls_t):
        t, F = int(np.asarray(state.frame)[0]), self.controls.velocity.shape[1]
        st, fut = state, []
        current = self.cstate.poses()
        for h in range(self.horizon):
            ct = jax.tree_util.tree_map(lambda a: a[:, min(t + h, F - 1)], self.controls)
            st, out = self.network_step(st, ct, self._chain_models)
            fut.append(ramped_qpos(self, current, t + h, out.target))
        self.runner.future = np.stack(fut)
        return super().step(state, controls_t)


class MaskedBufferedLoop(BufferedLoop):
    """``BufferedLoop`` whose chain's zero impulses are normalised to the training mean (``--chain-masked``)."""

    def __init__(self, models, controls, horizon: int, mask_impulses: bool = False, **kw):
        super().__init__(models, controls, horizon, **kw)
        if mask_impulses:
            self._stage_models = mask_impulse_inputs(self._stage_models, self._stage_models.config.layout)
        self.mask_impulses = bool(mask_impulses)


def run_arm(bundle, arm: str, frames: int, mpc_cfg: MPCConfig, fail_distance: float, seed: int, log=print,
            anchor: str | None = None, reanchor: bool = False, relative: bool = False,
            fail_core: bool = False, speed_ramp: float = 0.0, stand: float = 0.0, prewarm: float = 0.0,
            ground_feedback: bool = False, chain_phase: str = "module", chain_masked: bool = False,
            run_speed: float | None = None, push: tuple[float, int, float] | None = None) -> dict:
    bound = 1.0 if arm == "pd-bound1" else 0.0          # pd-bound1: the default demo's assist, for reference only
    fields = {} if anchor is None else {"anchor": anchor}
    gains = plant_pd(bundle.pd, mpc_cfg) if arm.startswith("mpc") else bundle.pd     # MPC arms: the plant's legs
    models = replace(bundle, root_bound=bound, pd=gains).models(None, use_dynamics=True, **fields)
    cfg = models.config
    opts = DemoOptions(frames=frames, seed=seed, terrain="flat", video="none",
                       **({} if run_speed is None else {"run_speed": float(run_speed)}))
    offsets = np.zeros((1, 2))
    controls = demo_controls(opts, cfg.layout, cfg.fps, bundle, offsets)
    if speed_ramp > 0 or stand > 0:          # a gentler start: standing for ``stand`` s, the speed ramped in from 0
        t_s = np.arange(frames) / cfg.fps - stand
        ramp = np.clip(t_s / speed_ramp if speed_ramp > 0 else (t_s >= 0).astype(float), 0.0, 1.0)
        controls = controls._replace(velocity=controls.velocity * ramp.astype(np.float32)[None, :, None])
    first = np.asarray(DEFAULT_PATH[1]) - np.asarray(DEFAULT_PATH[0])
    yaw0 = float(np.arctan2(first[0], first[1]))
    starts = np.asarray(DEFAULT_PATH[0], np.float64)[None]
    host = (LookaheadLoop(models, controls, mpc_cfg.horizon, chain_phase) if arm == "mpc-lookahead" else
            MaskedBufferedLoop(models, controls, mpc_cfg.horizon, predicted=arm == "mpc-predicted",
                         prewarm=int(round(prewarm * cfg.fps)), ground_feedback=ground_feedback,
                         chain_phase=chain_phase, mask_impulses=chain_masked)
            if arm in ("mpc-buffer", "mpc-predicted") else HostLoop(models, 1))
    if arm.startswith("mpc"):
        host.runner = MPCRunner(host.runner, np.asarray(models.sim.kp), mpc_cfg, arm.split("-", 1)[1],
                                fail_distance, reanchor, relative, fail_core)
    pushes = None
    if arm.startswith("mpc") and push is not None and push[0] > 0:     # (impulse N s, first frame, seconds)
        m0 = host.runner.m
        chest = next(b for b in range(m0.nbody) if "Chest" in (mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_BODY, b)
                                                                 or ""))
        n = max(1, int(round(push[2] * cfg.fps)))
        one = impulse(chest, int(push[1]), np.array([push[0], 0.0, 0.0]), 1.0 / cfg.fps, frames=n)  # canonical +x
        pushes = jax.tree_util.tree_map(lambda a: a[None], one)
    keys = jax.random.split(jax.random.PRNGKey(seed), 1)
    state = host.init(keys, jnp.asarray(starts, jnp.float32), jnp.full((1,), yaw0, jnp.float32), pushes=pushes)
    ctrl_t = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a[:, t]), controls)  # noqa: E731
    host.warmup(state, ctrl_t(0))
    times = np.zeros(frames)
    sim_p, tgt_p, failed, wf, wt, wp = [], [], [], [], [], []
    recorded = []                                    # the lifted targets the simulator stepped toward (nq,)
    for t in range(frames):
        t1 = time.perf_counter()
        state, out = host.step(state, ctrl_t(t))
        out = jax.device_get(out)
        times[t] = time.perf_counter() - t1
        recorded.append(np.array(host.runner._sims[0].prev_target if not arm.startswith("mpc") else host.runner.prev))
        sim_p.append(np.asarray(out.sim_positions)[0])
        tgt_p.append(np.asarray(out.target_positions)[0])
        failed.append(bool(np.asarray(out.failed)[0]))
        wf.append(np.asarray(out.wrench.force)[0])
        wt.append(np.asarray(out.wrench.torque)[0])
        wp.append(np.asarray(out.wrench.pushed)[0])
        if (t + 1) % 30 == 0:
            log(f"[{arm}] frame {t + 1}/{frames}: root height {sim_p[-1][cfg.root, 1]:.3f} m, "
                f"{np.median(times[:t + 1]) * 1e3:.0f} ms/frame (median)")
    sim_p, tgt_p = np.stack(sim_p), np.stack(tgt_p)
    force, torque = np.stack(wf), np.stack(wt)
    wrench = Wrench(force[None], torque[None], np.stack(wp)[None].astype(bool))      # push windows reported apart
    sk = models.skeleton
    rest = models.rest_pose
    standing = world_positions(sk, cfg.root, np.asarray(rest.root_pos)[None], np.asarray(rest.rotations)[None])[0]
    met = rollout_metrics(sim_p[None], np.array(failed)[None], sk, cfg.root, cfg.fps, standing=standing,
                          wrench=wrench)
    err = np.linalg.norm(sim_p - tgt_p, axis=-1).mean(-1)                  # (F,) m
    gap = np.linalg.norm(sim_p[:, cfg.root][:, [0, 2]] - tgt_p[:, cfg.root][:, [0, 2]], axis=-1)   # target root ahead
    vel = np.asarray(controls.velocity[0], np.float64)
    desired = starts[0][None] + np.concatenate([np.zeros((1, 2)), np.cumsum(vel[:-1], 0) / cfg.fps])
    follow = path_following(sim_p[:, cfg.root][:, [0, 2]], np.asarray(DEFAULT_PATH, np.float64), desired)
    c = met["per_character"][0]
    sec = int(round(cfg.fps))
    res = {
        "arm": arm, "root_bound": bound, "anchor": cfg.anchor, "reanchor": reanchor, "relative": relative,
        "fail_core": fail_core, "speed_ramp_s": speed_ramp, "stand_s": stand, "prewarm_s": prewarm,
        "ground_feedback": ground_feedback,
        "chain_phase": chain_phase if arm in ("mpc-buffer", "mpc-predicted", "mpc-lookahead") else None,
        "chain_impulses": ("masked" if chain_masked else "zeros") if arm in ("mpc-buffer", "mpc-predicted") else None,
        "frames": frames, "fps": cfg.fps,
        "fell": c["fell"], "first_fall_frame": c["first_fall_frame"], "fallen_frames": c["fallen_frames"],
        "failed_frames": c["failed_frames"], "min_root_height_m": c["min_root_height_m"],
        "standing_root_height_m": met["definitions"]["standing_root_height_m"],
        "mpjpe_mm": float(err.mean() * 1e3),
        "mpjpe_mm_before_fall": float(err[:c["first_fall_frame"]].mean() * 1e3) if c["fell"] and c["first_fall_frame"] else None,
        "path_following": follow, "distance_travelled_m": c["distance_travelled_m"],
        "external_wrench": met["external_wrench"],
        "external_wrench_max_abs": {"force": float(np.abs(force).max()), "torque": float(np.abs(torque).max())},
        "ms_per_frame": {"median": float(np.median(times) * 1e3), "mean": float(times.mean() * 1e3),
                         "p95": float(np.percentile(times, 95) * 1e3)},
        "root_gap_m_at": {f"{(t + 1) / cfg.fps:.1f}s": float(gap[t]) for t in range(sec // 2 - 1, frames, sec // 2)},
        "progress_m_at_first_fall": (path_following(sim_p[:c["first_fall_frame"] + 1, cfg.root][:, [0, 2]],
                                                    np.asarray(DEFAULT_PATH, np.float64))["progress_m"]
                                     if c["fell"] else None),
        "per_frame": {"root_height_m": [round(float(x), 4) for x in sim_p[:, cfg.root, 1]],
                      "target_root_height_m": [round(float(x), 4) for x in tgt_p[:, cfg.root, 1]],
                      "mpjpe_mm": [round(float(x) * 1e3, 1) for x in err],
                      "root_gap_m": [round(float(x), 4) for x in gap]},
        "per_second": {"root_height_m": [float(x) for x in sim_p[sec - 1::sec, cfg.root, 1]],
                       "mpjpe_mm": [float(err[i:i + sec].mean() * 1e3) for i in range(0, frames, sec)]},
    }
    if arm.startswith("mpc"):
        r = host.runner
        lg = r.log
        res["plan_ms"] = {"median": float(np.median(r.plan_s) * 1e3), "mean": float(np.mean(r.plan_s) * 1e3)}
        res["per_frame"].update({"failed_rollouts": [int(x["failed"]) for x in lg],
                                 "target_lift_m": [round(x, 4) for x in r.lift],
                                 "best_first_failed_frame": [int(x["best_first_failed_frame"]) for x in lg],
                                 "best_failed_body": [x["best_failed_body"] for x in lg]})
        res["per_second"].update({
            "cost_best": [float(np.mean([x["cost"] for x in lg[i:i + sec]])) for i in range(0, frames, sec)],
            "cost_pd": [float(np.mean([x["cost_pd"] for x in lg[i:i + sec]])) for i in range(0, frames, sec)],
            "failed_rollouts": [float(np.mean([x["failed"] for x in lg[i:i + sec]])) for i in range(0, frames, sec)],
        })
        res["mpc"] = {k: getattr(mpc_cfg, k) for k in mpc_cfg.__dataclass_fields__}
        res["fail_distance_m"] = fail_distance
        nf = np.array([x["failed"] for x in lg])
        res["frames_all_rollouts_failed"] = int((nf == mpc_cfg.samples).sum())
        res["first_frame_half_rollouts_failed"] = int(np.argmax(nf >= mpc_cfg.samples / 2)) if (nf >= mpc_cfg.samples / 2).any() else None
        res["first_frame_all_rollouts_failed"] = int(np.argmax(nf == mpc_cfg.samples)) if (nf == mpc_cfg.samples).any() else None
        res["best_is_pd_share"] = float(np.mean([x["best"] == 1 for x in lg]))
    host.close()
    res["_targets"] = np.stack(recorded)
    return res


def replay_recorded(bundle, tq: np.ndarray, mpc_cfg: MPCConfig, fail_distance: float, log=print) -> dict:
    """Open-loop controls on a recorded target sequence ``tq`` (F, nq) (the ``pd-bound1`` arm's: a walk the loop
    produced with the assist on, MPJPE about 45 mm) at root bound 0, to separate what the reference knows from
    the loop's feedback: ``mpc-known``: ``track_mpc`` (the replay's MPC, the whole future known; its failure rule
    resets the character, counted); ``mpc-hold``: ``MPCRunner`` with the held reference (one frame known), no
    reset; ``pd``: the package PD (``CSim``), no reset. Fall: root z below half the targets' median root z."""
    from pomp_jax.sim.mpc import track_mpc
    from pomp_jax.sim.runner import CRunner
    models = replace(bundle, root_bound=0.0).models(None, use_dynamics=True)
    meta, kp = models.sim.meta, np.asarray(models.sim.kp, np.float64)
    m0 = meta.mj_model
    ids = np.array([b for b in range(1, m0.nbody) if m0.body_rootid[b] == 1])
    d = mujoco.MjData(m0)
    ref = np.zeros((len(tq), len(ids), 3))
    for i, q in enumerate(tq):
        d.qpos[:] = q
        mujoco.mj_kinematics(m0, d)
        ref[i] = d.xpos[ids] @ C2M
    half = 0.5 * float(np.median(tq[:, 2]))
    fps, K = meta.config.fps, meta.config.substeps

    def summary(q: np.ndarray, wf: np.ndarray, wt: np.ndarray, seconds: float, resets=None) -> dict:
        err = np.zeros(len(q))
        for i, qi in enumerate(q):
            d.qpos[:] = qi
            mujoco.mj_kinematics(m0, d)
            err[i] = np.linalg.norm(d.xpos[ids] @ C2M - ref[i], axis=-1).mean()
        fallen = np.flatnonzero(q[:, 2] < half)
        far = np.flatnonzero(err > 0.25)
        out = {"fell": bool(fallen.size), "first_fall_frame": int(fallen[0]) if fallen.size else None,
               "mean_body_error_mm": float(err.mean() * 1e3),
               "first_frame_mean_body_error_above_0.25m": int(far[0]) if far.size else None,
               "root_gap_m_per_second": [float(np.linalg.norm(q[i, 0:2] - tq[i, 0:2])) for i in range(59, len(q), 60)],
               "external_wrench_max_abs": {"force": float(np.abs(wf).max()), "torque": float(np.abs(wt).max())},
               "ms_per_frame": float(seconds / len(q) * 1e3)}
        if resets is not None:
            out["resets"] = int(resets.sum())
            out["first_reset_frame"] = int(np.flatnonzero(resets)[0]) if resets.any() else None
        return out

    res = {"fall_root_z_m": half}
    t0 = time.perf_counter()
    q, _, failed, wr, _ = track_mpc(m0, kp, tq, ref, ids, meta.collider_geoms, fps, K, fail_distance, mpc_cfg)
    res["mpc-known"] = summary(q, wr.force, wr.torque, time.perf_counter() - t0, failed)
    log(f"[recorded/mpc-known] {res['mpc-known']}")
    for name in ("mpc-hold", "pd"):
        runner = CRunner.from_sim(models.sim, 1, terrain=None, faults=None,
                                  setpoint=SetPoint(True, "none", True))      # lift, interpolate (the loop's)
        if name == "mpc-hold":
            runner = MPCRunner(runner, kp, mpc_cfg, "hold", fail_distance)
            runner.inner.reset_qpos(tq[:1])
            runner._sync_in()
        else:
            runner.reset_qpos(tq[:1])
        cs = runner.csim if name == "mpc-hold" else runner._sims[0]
        q, wf, wt = np.zeros_like(tq), np.zeros((len(tq), K)), np.zeros((len(tq), K))
        q[0] = tq[0]
        t0 = time.perf_counter()
        for i in range(1, len(tq)):
            if name == "mpc-hold":
                rp, rr = qpos_to_poses_np(cs.pm, tq[i:i + 1])
                runner.step(CState((cs,)), Pose(rp, rr))
            else:
                runner.step_qpos(CState((cs,)), tq[i:i + 1])
            q[i] = cs.data.qpos
            wf[i], wt[i] = cs.wrench.force, cs.wrench.torque
        res[name] = summary(q, wf, wt, time.perf_counter() - t0)
        log(f"[recorded/{name}] {res[name]}")
    return res


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="model folder (default: the shipped one)")
    ap.add_argument("--frames", type=int, default=180, help="frames per arm (60 fps; default 180 = 3 s)")
    ap.add_argument("--arms", nargs="+", default=["pd", "mpc-hold", "mpc-velocity"],
                    choices=["pd", "pd-bound1"] + [f"mpc-{r}" for r in REFERENCES],
                    help="pd: the package PD at bound 0; pd-bound1: the default demo's PD + assist (reference for "
                         "the loop's tracking, not a bound-0 result); mpc-*: the MPC with that horizon reference")
    ap.add_argument("--samples", type=int, default=MPCConfig.samples)
    ap.add_argument("--horizon", type=int, default=MPCConfig.horizon)
    ap.add_argument("--sigma", type=float, default=MPCConfig.sigma)
    ap.add_argument("--limit", type=float, default=MPCConfig.limit, help="bound on the set-point offsets (rad)")
    ap.add_argument("--dofs", default=MPCConfig.dofs, choices=["legs_torso", "all"])
    ap.add_argument("--leg-kp", type=float, default=0.0,
                    help="MPC arms: the plant's leg kp (N m/rad; default 0: the package PD's, as the runs in "
                         "docs/physics.md; the replay's MPC default, MPCConfig.leg_kp, falls in the walk here: "
                         "mpc.plant_pd)")
    ap.add_argument("--foot-kp", type=float, default=0.0,
                    help="MPC arms: the plant's foot kp (N m/rad; 0: the package PD's)")
    ap.add_argument("--torso-kp", type=float, default=0.0,
                    help="MPC arms: the plant's torso kp (N m/rad; 0: the package PD's)")
    ap.add_argument("--fail-distance", type=float, default=0.5,
                    help="m: a horizon frame whose body is this far from the extrapolated target fails (0.5: "
                         "the replay's)")
    ap.add_argument("--anchor", choices=["kinematic", "simulated", "tracked"], default=None,
                    help="the loop's root anchor (loop.LoopConfig.anchor; default: the model's, 'kinematic': the "
                         "target's root frame integrates on its own and can run away from the character)")
    ap.add_argument("--reanchor", action="store_true",
                    help="MPC arms: move the horizon's reference horizontally onto the character before each plan "
                         "(MPCRunner._reanchored): track the motion relative to where the character is")
    ap.add_argument("--relative", action="store_true",
                    help="MPC arms: the body term and the failure rule on bodies about their root's horizontal "
                         "position (SamplingMPC(relative=True)): a lagging character is not failed, a falling one is")
    ap.add_argument("--fail-core", action="store_true",
                    help="MPC arms: the failure rule on the pelvis, spine, chest, neck and head only (a swing foot out "
                         "of phase with the predicted reference does not fail a rollout; a fall does)")
    ap.add_argument("--recorded", action="store_true",
                    help="with the pd-bound1 arm: also run its recorded targets open loop at bound 0 "
                         "(replay_recorded: the MPC with the future known, with the held reference, the PD)")
    ap.add_argument("--speed-ramp", type=float, default=0.0, metavar="SECONDS",
                    help="the commanded speed ramped in from 0 over this many seconds (default 0: the demo's)")
    ap.add_argument("--stand", type=float, default=0.0, metavar="SECONDS",
                    help="zero commanded speed for this many seconds before the (ramped) walk starts")
    ap.add_argument("--prewarm", type=float, default=0.0, metavar="SECONDS",
                    help="mpc-buffer / mpc-predicted: the network chain runs this long standing before frame 0 and "
                         "the character starts in its last pose and velocity (not from the rest pose)")
    ap.add_argument("--ground-feedback", action="store_true",
                    help="mpc-buffer: each committed target is moved vertically onto the ground (colliders at the "
                         "ground clearance) before the chain reads it back and the simulator tracks it")
    ap.add_argument("--chain-phase", choices=["module", "predicted"], default="module",
                    help="mpc-buffer / mpc-predicted / mpc-lookahead: the network's chain ahead of the simulator "
                         "runs the phase module on its own output "
                         "(default) or feeds its predicted phase back, as kinematic-only rollouts do")
    ap.add_argument("--chain-masked-impulses", action="store_true",
                    help="mpc-buffer: the chain's impulse inputs normalised to the training mean (as pomp eval's "
                         "kinematic-only rollouts), not zero impulses")
    ap.add_argument("--run-speed", type=float, default=None, metavar="M_PER_S",
                    help="the demo path's second half at this speed (default: the demo's 3.0 m/s; 1.3: walk throughout)")
    ap.add_argument("--push-impulse", type=float, default=0.0, metavar="N_S",
                    help="MPC arms: a push on the chest along canonical +x (world), of this impulse (N s; 0: none), "
                         "unknown to the rollouts")
    ap.add_argument("--push-frame", type=int, default=180, help="the push's first frame (default 180: 3 s)")
    ap.add_argument("--push-seconds", type=float, default=0.2, help="the push's duration (default 0.2 s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "closed_loop_mpc.json")
    a = ap.parse_args(argv)
    bundle = load_bundle(a.model)
    mpc_cfg = MPCConfig(samples=a.samples, horizon=a.horizon, sigma=a.sigma, limit=a.limit, dofs=a.dofs, seed=a.seed,
                        leg_kp=a.leg_kp, foot_kp=a.foot_kp, torso_kp=a.torso_kp)
    arms = {}
    for arm in a.arms:
        t0 = time.perf_counter()
        arms[arm] = run_arm(bundle, arm, a.frames, mpc_cfg, a.fail_distance, a.seed, anchor=a.anchor,
                             reanchor=a.reanchor, relative=a.relative,
                             fail_core=a.fail_core, speed_ramp=a.speed_ramp, stand=a.stand,
                             prewarm=a.prewarm, ground_feedback=a.ground_feedback, chain_phase=a.chain_phase,
                             chain_masked=a.chain_masked_impulses, run_speed=a.run_speed,
                             push=(a.push_impulse, a.push_frame, a.push_seconds))
        arms[arm]["seconds"] = time.perf_counter() - t0
        r = arms[arm]
        targets = r.pop("_targets")
        if arm == "pd-bound1" and a.recorded:
            r["recorded_targets_at_bound_0"] = replay_recorded(bundle, targets, mpc_cfg, a.fail_distance)
        print(f"[{arm}] fell {r['fell']} (first fall frame {r['first_fall_frame']}), MPJPE {r['mpjpe_mm']:.1f} mm, "
              f"progress {r['path_following']['progress_m']:.2f} m, |F| max {r['external_wrench_max_abs']['force']}, "
              f"{r['ms_per_frame']['median']:.0f} ms/frame")
    out = {"what": "closed loop at root bound 0: package PD vs sampling MPC against the held / extrapolated target",
           "model": str(a.model), "terrain": "flat",
           "pushes": None if not a.push_impulse else {"impulse_ns": a.push_impulse, "frame": a.push_frame,
                                                      "seconds": a.push_seconds, "body": "Chest", "direction": "canonical +x (world)"}, "seed": a.seed, "code": code_state(),
           "command": "experiments/closed_loop_mpc.py " + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
           "mpc": asdict(mpc_cfg), "arms": arms}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main()

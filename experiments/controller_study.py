"""Issue 19's controller study: clip success and MPJPE of the replay against the allowed root assist.

Per clip (the replay's own targets: ``ClipReplayer.targets``, with or without ``SimulateConfig.fit_feet``) and
per root bound b (body weights), each controller tracks the clip's first ``--frames`` frames in C MuJoCo,
``substeps`` physics steps per frame, with the replay's failure rule (a joint more than ``fail_distance``, 0.5 m,
from the mocap: reset to the reference pose and velocity of that frame; PHC's clip success = no reset):

- ``pd``: today's controller through the simulator boundary (``ClipReplayer.make_runner`` + ``track``: the PD of
  eq. 1 plus the residual root force / torque bounded by b m g and b m g x stature);
- ``id-nnls``, ``mjid`` and ``simbicon``: the research controllers of ``research_controllers.py`` (joint torques
  only, the ground acting through MuJoCo's contacts), with the ablation assist ``research_controllers.assist_wrench``
  (|F| <= b m g, |tau| <= b m g x 1 m) known to their plan. Their set point moves over the substeps like the
  replay's (``mj_integratePos`` of the frame's forward velocity), with reference velocities (central
  differences of the targets) and accelerations (their frame differences) as feed-forward;
- ``mpc``: predictive sampling over the package PD's set-point offsets, the package's own MPC
  (``pomp_jax.sim.mpc``: ``track_mpc``, ``MPCConfig``; ``run_mpc``), its rollouts
  in C MuJoCo from the character's state (the assist ``research_controllers.assist_wrench``, when b > 0, in its
  rollouts too, through ``SamplingMPC``'s ``assist``). Seeded (``MPCConfig.seed``), so deterministic too.

Reported per controller, feet and bound (``summary``; per clip in ``rows``): clip success, MPJPE (mm, the
replay's definition: simulated skeleton FK against the mocap, world frame, mean over frames and simulated joints,
a reset frame counted at its reset pose), reset frames, the controller's cost per substep (ms; ``pd``: its
``torques_np`` timed on the recorded states) and the whole step's, and the external wrench on the root
(``pomp_jax.sim.wrench``: mean / 95th percentile of |F| / (m g) and |tau| / (m g x 1 m), share of physics steps
above 5 %). Deterministic (no random draws but the MPC's seeded noise).

    .venv/bin/python experiments/controller_study.py --dataset /tmp/ds --fit-feet --also-shipped pd \\
        --json experiments/results/controller_study.json
    .venv/bin/python experiments/controller_study.py --render experiments/results/controller_study.json \\
        --write-doc docs/physics.md          # the generated tables of docs/physics.md, from the JSON
    .venv/bin/python experiments/controller_study.py --smoke        # one synthetic clip, seconds
"""

from __future__ import annotations

import argparse
import copy
import json
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import mujoco
import numpy as np
from common import REPO, run_record, write_json
from research_controllers import IDNNLS, MJID, IDNNLSParams, MJIDParams, Simbicon, SimbiconParams, assist_wrench
from scipy.ndimage import uniform_filter1d
from tqdm import tqdm

from pomp_jax.motion.dataset import PreparedDataset
from pomp_jax.motion.features import foot_joints
from pomp_jax.motion.skeleton import fk_clip
from pomp_jax.sim.character import C2M, foot_colliders
from pomp_jax.sim.dataset_sim import choose_reference_clip
from pomp_jax.sim.mpc import MPCConfig, track_mpc
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer, SimulateConfig, Targets
from pomp_jax.sim.wrench import RootWrench, Wrench, pooled_summary, wrench_summary

VAL_CLIPS = ("dataset-2_walk_normal_008", "dataset-2_walk_active_022", "dataset-2_run_normal_024",
             "dataset-2_run_normal_025", "dataset-2_walk-turn-left_normal_015", "dataset-2_walk-turn-right_normal_016")
BOUNDS = (1.0, 0.5, 0.2, 0.1, 0.05, 0.0)
CONTROLLERS = ("pd", "id-nnls", "mjid", "simbicon", "mpc")
DOC_BEGIN, DOC_END = "<!-- controller_study: begin (generated) -->", "<!-- controller_study: end -->"


# ---------------------------------------------------------------------------------------------- references
def reference_motion(model: mujoco.MjModel, tq: np.ndarray, fps: float):
    """(vf, vc, ac) (F, nv): forward-difference velocity of each frame, central velocity, its frame difference."""
    F, dt = len(tq), 1.0 / fps
    vf = np.zeros((F, model.nv))
    for i in range(1, F):
        mujoco.mj_differentiatePos(model, vf[i], dt, tq[i - 1], tq[i])
    vf[0] = vf[1]
    vc = vf.copy()
    vc[:-1] = 0.5 * (vf[:-1] + vf[1:])
    ac = np.zeros_like(vc)
    ac[1:] = (vc[1:] - vc[:-1]) / dt
    ac[0] = ac[1]
    return vf, vc, ac


def _world_angvel(q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    e, r = np.zeros(3), np.zeros(9)
    mujoco.mju_subQuat(e, q1, q0)
    mujoco.mju_quat2Mat(r, q0)
    return r.reshape(3, 3) @ e / dt


def mjid_features(model: mujoco.MjModel, tq: np.ndarray, fps: float, bodies, contacts: np.ndarray,
                  clearance: float, smooth: int = 3) -> dict:
    """MJID's reference features of the target poses tq (F, nq): centre of mass (F, 3) with its velocity and
    acceleration (gradients, each smoothed over ``smooth`` frames), foot bodies' world position (F, K, 3),
    quaternion (F, K, 4), 6-D velocity and acceleration (F, K, 6); swing feet lifted by ``clearance`` times the
    7-frame mean of 1 - contacts (F, K)."""
    d, F, dt = mujoco.MjData(model), len(tq), 1.0 / fps
    com, fp, fq = np.zeros((F, 3)), np.zeros((F, len(bodies), 3)), np.zeros((F, len(bodies), 4))
    for i in range(F):
        d.qpos[:] = tq[i]
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        com[i], fp[i], fq[i] = d.subtree_com[1], d.xpos[bodies], d.xquat[bodies]
    sm = (lambda x: uniform_filter1d(x, smooth, axis=0)) if smooth > 1 else (lambda x: x)
    cv = sm(np.gradient(com, dt, axis=0))
    fv = np.zeros((F, len(bodies), 6))
    fv[..., 0:3] = np.gradient(fp, dt, axis=0)
    for i in range(F):
        i0, i1 = max(i - 1, 0), min(i + 1, F - 1)
        for k in range(len(bodies)):
            fv[i, k, 3:6] = _world_angvel(fq[i0, k], fq[i1, k], (i1 - i0) * dt)
    swing = uniform_filter1d(1.0 - contacts.astype(np.float64), 7, axis=0)
    fp[..., 2] += clearance * swing
    fv[..., 2] += clearance * np.gradient(swing, dt, axis=0)
    return {"com": com, "com_vel": cv, "com_acc": sm(np.gradient(cv, dt, axis=0)), "foot_pos": fp, "foot_quat": fq,
            "foot_vel": fv, "foot_acc": sm(np.gradient(fv, dt, axis=0)), "contact": contacts}


def _lerp_quat(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    e, q = np.zeros(3), q0.copy()
    mujoco.mju_subQuat(e, q1, q0)
    mujoco.mju_quatIntegrate(q, e, w)
    return q


def substep_features(f: dict, i: int, w: float) -> dict:
    """MJID's features between frames i - 1 and i at fraction w (accelerations: frame i's)."""
    lerp = lambda k: (1 - w) * f[k][i - 1] + w * f[k][i]
    return {"com": lerp("com"), "com_vel": lerp("com_vel"), "com_acc": f["com_acc"][i], "foot_pos": lerp("foot_pos"),
            "foot_quat": np.array([_lerp_quat(a, b, w) for a, b in zip(f["foot_quat"][i - 1], f["foot_quat"][i])]),
            "foot_vel": lerp("foot_vel"), "foot_acc": f["foot_acc"][i], "contact": f["contact"][i]}


# ---------------------------------------------------------------------------------------------- one run
def foot_tables(rep: ClipReplayer, t: Targets, model: mujoco.MjModel, contacts: np.ndarray):
    """(every foot collider's box geom, [(body, geom)] of the swing-tracked feet (not a child of another foot
    collider's body: heels, not toes), their contact columns (F, K) bool)."""
    column = {rep.sk.names[j]: k for k, j in enumerate(foot_joints(rep.sk))}
    geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) for n in foot_colliders(t.ch)]
    bodies = {int(model.geom_bodyid[g]) for g in geoms}
    feet = [(int(model.geom_bodyid[g]), g) for g in geoms
            if int(model.body_parentid[model.geom_bodyid[g]]) not in bodies]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b, _ in feet]
    con = np.stack([np.asarray(contacts)[:, column[n]] > 0.5 for n in names], -1)
    return geoms, feet, con


def side_contacts(rep: ClipReplayer, model: mujoco.MjModel, feet, contacts: np.ndarray) -> np.ndarray:
    """(F, K) bool: a side is labelled down when its foot body or any child of it (the toes) is."""
    column = {rep.sk.names[j]: k for k, j in enumerate(foot_joints(rep.sk))}
    c = np.asarray(contacts) > 0.5
    out = []
    for b, _ in feet:
        bodies = [x for x in range(model.nbody) if x == b or int(model.body_parentid[x]) == b]
        cols = [column[n] for n in (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, x) for x in bodies)
                if n in column]
        out.append(c[:, cols].any(-1))
    return np.stack(out, -1)


def run_pd(rep: ClipReplayer, t: Targets, tq: np.ndarray, bound: float) -> dict:
    """Today's PD with root bound ``bound`` through the simulator boundary (the replay's ``track``)."""
    runner = rep.make_runner(t.ch, t.model, bound)
    t0 = time.perf_counter()
    qpos, _, failed, wr = rep.track(runner, t.body_ids, tq, t.ref[:len(tq)])
    seconds = time.perf_counter() - t0
    ctrl, zero = runner.controller, np.zeros(t.model.nv)
    t1 = time.perf_counter()
    for q, q_ref in zip(qpos, tq):
        ctrl.torques_np(q, zero, q_ref, zero)
    ctrl_ms = 1000 * (time.perf_counter() - t1) / len(tq)
    return {"qpos": qpos, "failed": failed, "wrench": wr, "controller_ms": ctrl_ms,
            "step_ms": 1000 * seconds / max(wr.force.size, 1)}


def run_research(rep: ClipReplayer, t: Targets, tq: np.ndarray, controller: str, bound: float,
                 contacts: np.ndarray, id_params: IDNNLSParams | None = None,
                 mj_params: MJIDParams | None = None, sb_params: SimbiconParams | None = None) -> dict:
    """ID-NNLS, MJID or SIMBICON (``controller``; parameters default to the dataclasses' defaults, the study's)
    with the ablation assist ``bound``, on a copy of the clip's model (ID-NNLS, MJID: with no joint damping;
    SIMBICON: the package PD's gains, damping in the model); the replay's failure rule and reset (module doc)."""
    id_params, mj_params = id_params or IDNNLSParams(), mj_params or MJIDParams()
    sb_params = sb_params or SimbiconParams()
    model = copy.deepcopy(t.model)
    if controller == "simbicon":
        runner = rep.make_runner(t.ch, model, 0.0)           # writes the PD's kd into the model's damping
        kp = np.asarray(runner.controller.kp, np.float64)
        runner.close()
    else:
        model.dof_damping[:] = 0.0
    data = mujoco.MjData(model)
    F, K, fps = len(tq), rep.cfg.substeps, rep.fps
    dt = 1.0 / fps
    vf, vc, ac = reference_motion(model, tq, fps)
    geoms, feet, con = foot_tables(rep, t, model, contacts[:F])
    if controller == "id-nnls":
        ctl = IDNNLS(model, geoms, id_params)
    elif controller == "simbicon":
        ctl = Simbicon(model, feet, kp, sb_params)
        side = side_contacts(rep, model, feet, contacts[:F])
        feats = mjid_features(model, tq, fps, [b for b, _ in feet], side, 0.0)
        swing = uniform_filter1d(1.0 - side.astype(np.float64), 7, axis=0)
    else:
        ctl = MJID(model, feet, mj_params)
        feats = mjid_features(model, tq, fps, [b for b, _ in feet], con, mj_params.clearance)
    measure = RootWrench.of(model)

    def reset(i: int) -> None:
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = tq[i], vc[i]
        mujoco.mj_forward(model, data)

    qpos, failed = np.zeros((F, model.nq)), np.zeros(F, bool)
    force, torque = np.zeros((F - 1, K)), np.zeros((F - 1, K))
    sp, ctrl_s = np.zeros(model.nq), 0.0
    reset(0)
    qpos[0] = data.qpos
    t0 = time.perf_counter()
    for i in range(1, F):
        for s in range(K):
            w = (s + 1) / K
            sp[:] = tq[i - 1]
            mujoco.mj_integratePos(model, sp, vf[i], w * dt)
            v_ref = (1 - w) * vc[i - 1] + w * vc[i]
            mujoco.mj_forward(model, data)
            t1 = time.perf_counter()
            if controller == "id-nnls":
                out = ctl(model, data, sp, v_ref, ac[i], bound)
            elif controller == "simbicon":
                f = substep_features(feats, i, w)
                out = ctl(model, data, {"q": sp, "v": v_ref, "com": f["com"], "com_vel": f["com_vel"],
                                        "stance": f["contact"], "swing": (1 - w) * swing[i - 1] + w * swing[i]},
                          bound)
            else:
                out = ctl(model, data, {"q": sp, "v": v_ref, "a": ac[i], **substep_features(feats, i, w)}, bound)
            ctrl_s += time.perf_counter() - t1
            data.qfrc_applied[:] = out
            mujoco.mj_step(model, data)
            force[i - 1, s], torque[i - 1, s] = measure.ratios_np(model, data)
        ok = np.all(np.isfinite(data.qpos))
        dist = np.linalg.norm(data.xpos[t.body_ids] @ C2M - t.ref[i], axis=-1) if ok else np.inf
        if not np.all(dist <= rep.cfg.fail_distance):
            failed[i] = True
            reset(i)
        qpos[i] = data.qpos
    n = max(force.size, 1)
    return {"qpos": qpos, "failed": failed, "wrench": Wrench(force, torque, np.zeros_like(force, bool)),
            "controller_ms": 1000 * ctrl_s / n, "step_ms": 1000 * (time.perf_counter() - t0) / n}


def mpc_assist(model: mujoco.MjModel, bound: float):
    """The ablation assist (``assist_wrench``, bound ``bound``) as ``SamplingMPC``'s ``assist``: (model, data, q*,
    v*) -> (6,), the mass matrix from ``data``'s last ``mj_forward`` / ``mj_step``; None at bound 0."""
    if bound <= 0:
        return None
    mass, M = float(np.sum(model.body_mass)), np.zeros((model.nv, model.nv))

    def assist(m: mujoco.MjModel, data: mujoco.MjData, q_ref: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        mujoco.mj_fullM(m, data, M)
        return assist_wrench(data, M, mass, q_ref, v_ref, bound)

    return assist


def run_mpc(rep: ClipReplayer, t: Targets, tq: np.ndarray, bound: float = 0.0,
            mpc_params: MPCConfig | None = None) -> dict:
    """Predictive sampling over the package PD's set-point offsets: the replay's MPC loop
    (``pomp_jax.sim.mpc.track_mpc``: its failure rule and reset) on the study's targets ``tq``, with the ablation
    assist ``bound`` in its rollouts and in the character's steps (``mpc_assist``, none at 0)."""
    model = copy.deepcopy(t.model)
    plant = copy.copy(rep)                                   # the MPC's plant gains (mpc.plant_pd): compliant legs
    plant.cfg = replace(rep.cfg, controller="mpc", mpc=mpc_params or MPCConfig())
    runner = plant.make_runner(t.ch, model, 0.0)             # writes the plant's kd into the model's damping
    kp = np.asarray(runner.controller.kp, np.float64)
    runner.close()
    t0 = time.perf_counter()
    qpos, _, failed, wrench, plan_s = track_mpc(model, kp, tq, t.ref[:len(tq)], t.body_ids, t.geoms, rep.fps,
                                                rep.cfg.substeps, rep.cfg.fail_distance, mpc_params or MPCConfig(),
                                                assist=mpc_assist(model, bound))
    n = max(wrench.force.size, 1)
    return {"qpos": qpos, "failed": failed, "wrench": wrench,
            "controller_ms": 1000 * plan_s / n, "step_ms": 1000 * (time.perf_counter() - t0) / n}


def mpjpe_mm(rep: ClipReplayer, t: Targets, qpos: np.ndarray, name: str) -> float:
    """The replay's MPJPE (``ClipReplayer.replay``): simulated skeleton FK against the mocap, world, mm."""
    world = fk_clip(rep.simulated_clip(t, qpos, name)).astype(np.float64)
    return float(1000 * np.linalg.norm(world[:, t.sim_j] - t.world[:len(qpos), t.sim_j], axis=-1).mean())


# ---------------------------------------------------------------------------------------------- the study
def _load_cache(cache_dir: Path | None, name: str, steps: int) -> dict:
    p = cache_dir / f"{name}.retarget{steps}.npz" if cache_dir else None
    if p is None or not p.exists():
        return {}
    with np.load(p) as z:
        return {(name, steps): (z["root_pos"], z["rotations"], z["rms"])}


def _save_cache(cache_dir: Path | None, cache: dict, name: str, steps: int) -> None:
    if cache_dir and (name, steps) in cache:
        cache_dir.mkdir(parents=True, exist_ok=True)
        root_pos, rot, rms = cache[(name, steps)]
        np.savez(cache_dir / f"{name}.retarget{steps}.npz", root_pos=root_pos, rotations=rot, rms=rms)


def plan(controllers, fit_feet: bool, also_shipped) -> list[tuple[str, str]]:
    """[(controller, feet)] to run: every controller on the refitted feet with ``fit_feet`` (else the shipped
    ones), plus ``also_shipped`` controllers on the shipped feet."""
    first = "refit" if fit_feet else "shipped"
    out = [(c, first) for c in controllers]
    return out + [(c, "shipped") for c in also_shipped if (c, "shipped") not in out]


def study(ds: PreparedDataset, clips, frames: int, bounds, runs, sim_cfg: SimulateConfig,
          cache_dir: Path | None = None, progress: bool = True,
          sb_params: SimbiconParams | None = None, mpc_params: MPCConfig | None = None,
          mpc_bounds=None) -> tuple[list[dict], dict]:
    """Every (controller, feet) of ``runs`` at every bound on every clip: (per-clip rows, {(controller, feet,
    bound): [Wrench per clip]}); ``sb_params``, ``mpc_params``: SIMBICON's and the MPC's parameters (None: the
    defaults); ``mpc_bounds``: the MPC only at those of ``bounds`` (None: all)."""
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    rows, wrenches = [], {}
    at_b = {c: [x for x in bounds if c != "mpc" or mpc_bounds is None or x in mpc_bounds] for c, _ in runs}
    per_clip = sum(len(at_b[c]) for c, _ in runs)
    bar = tqdm(total=len(clips) * per_clip, unit="run", disable=not progress, dynamic_ncols=True)
    for name in clips:
        a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
        cache = _load_cache(cache_dir, name, sim_cfg.retarget_steps)
        for feet in dict.fromkeys(f for _, f in runs):
            rep = ClipReplayer(ds.skeleton(), ds.fps, ref, replace(sim_cfg, fit_feet=feet == "refit"), cache=cache)
            t = rep.targets(name, a["local_rotations"], a["local_translations"], a["contacts"])
            _save_cache(cache_dir, cache, name, sim_cfg.retarget_steps)
            tq = t.target_qpos[:frames]
            for controller in [c for c, f in runs if f == feet]:
                for b in at_b[controller]:
                    bar.set_description(f"{name[-24:]} {controller} {feet} b={b:g}")
                    if controller == "pd":
                        r = run_pd(rep, t, tq, b)
                    elif controller == "mpc":
                        r = run_mpc(rep, t, tq, b, mpc_params)
                    else:
                        r = run_research(rep, t, tq, controller, b, a["contacts"], sb_params=sb_params)
                    ew = wrench_summary(r["wrench"])
                    rows.append({"controller": controller, "feet": feet, "bound": b, "clip": name, "frames": len(tq),
                                 "mpjpe_mm": mpjpe_mm(rep, t, r["qpos"], name), "resets": int(r["failed"].sum()),
                                 "first_reset": int(np.argmax(r["failed"])) if r["failed"].any() else None,
                                 "controller_ms": r["controller_ms"], "step_ms": r["step_ms"], "external_wrench": ew,
                                 "foot_fit": t.foot_fit})
                    wrenches.setdefault((controller, feet, b), []).append(r["wrench"])
                    bar.update(1)
                    bar.write(f"{name} {controller} {feet} b={b:g}: {rows[-1]['mpjpe_mm']:.1f} mm, "
                              f"{rows[-1]['resets']} resets, |F|/mg {ew['outside_push']['force_mean']:.3f}, "
                              f"{r['controller_ms']:.2f} ms/substep")
    bar.close()
    return rows, wrenches


def summarise(rows: list[dict], wrenches: dict) -> list[dict]:
    """Per (controller, feet, bound): clips, frames, clip success, frame-weighted MPJPE, resets, mean controller
    and step ms per substep, and the external wrench pooled over the clips' physics steps."""
    out = []
    for key, ws in wrenches.items():
        sel = [r for r in rows if (r["controller"], r["feet"], r["bound"]) == key]
        fr = sum(r["frames"] for r in sel)
        out.append({"controller": key[0], "feet": key[1], "bound": key[2], "clips": len(sel), "frames": fr,
                    "clip_success": float(np.mean([r["resets"] == 0 for r in sel])),
                    "mpjpe_mm": sum(r["mpjpe_mm"] * r["frames"] for r in sel) / fr,
                    "resets": sum(r["resets"] for r in sel),
                    "controller_ms": float(np.mean([r["controller_ms"] for r in sel])),
                    "step_ms": float(np.mean([r["step_ms"] for r in sel])),
                    "external_wrench": pooled_summary(ws)})
    return out


# ---------------------------------------------------------------------------------------------- tables
LABELS = {("pd", "shipped"): "PD, built feet", ("pd", "refit"): "PD, refitted feet",
          ("id-nnls", "refit"): "ID-NNLS", ("mjid", "refit"): "MJID",
          ("simbicon", "refit"): "SIMBICON", ("simbicon", "shipped"): "SIMBICON, built feet",
          ("mpc", "refit"): "MPC", ("mpc", "shipped"): "MPC, built feet",
          ("id-nnls", "shipped"): "ID-NNLS, built feet", ("mjid", "shipped"): "MJID, built feet"}


def tables(res: dict) -> list[str]:
    """Markdown: the success / MPJPE curve against the bound (one column per controller and feet), then every
    summary row with its external wrench and cost."""
    summ = res["summary"]
    keys = list(dict.fromkeys((s["controller"], s["feet"]) for s in summ))
    bounds = sorted({s["bound"] for s in summ}, reverse=True)
    at = {(s["controller"], s["feet"], s["bound"]): s for s in summ}
    lines = ["| root bound (m g) | " + " | ".join(LABELS.get(k, " ".join(k)) for k in keys) + " |",
             "|---|" + "---|" * len(keys)]
    for b in bounds:
        cells = []
        for k in keys:
            s = at.get((*k, b))
            cells.append("-" if s is None else f"{100 * s['clip_success']:.0f} % / {s['mpjpe_mm']:.1f} mm / "
                                               f"{s['resets']}")
        lines.append(f"| {b:g} | " + " | ".join(cells) + " |")
    lines += ["", ("Cells: clip success / MPJPE / reset frames. Each summary row with the external wrench on the root "
              "(over all physics steps) and the cost per physics substep:"), "",
              ("| controller | bound | clip success | MPJPE (mm) | resets | F/(m g) mean / p95 | "
              "tau/(m g 1 m) mean | steps > 5 % | controller ms | step ms |"),
              "|---|---|---|---|---|---|---|---|---|---|"]
    for k in keys:
        for b in bounds:
            s = at.get((*k, b))
            if s is None:
                continue
            w = s["external_wrench"]["outside_push"]
            lines.append(f"| {LABELS.get(k, ' '.join(k))} | {b:g} | {100 * s['clip_success']:.0f} % | "
                         f"{s['mpjpe_mm']:.1f} | {s['resets']} | {w['force_mean']:.3f} / {w['force_p95']:.3f} | "
                         f"{w['torque_mean']:.3f} | {100 * w['share_above']:.1f} % | {s['controller_ms']:.2f} | "
                         f"{s['step_ms']:.2f} |")
    return lines


def doc_section(res: dict) -> list[str]:
    """The generated block of docs/physics.md: provenance, the tables, the replay target's standing."""
    zero = [s for s in res["summary"] if s["bound"] == 0.0]
    best = min(zero, key=lambda s: (-s["clip_success"], s["mpjpe_mm"])) if zero else None
    clips = res["clips"]
    lines = [DOC_BEGIN, "", (f"Generated by `experiments/controller_study.py --render` from `{res['json']}` (command: "
             f"`{res['command']}`; {res['date']}, commit {str(res['code'].get('commit', '?'))[:12]}"
             f"{' with local changes' if res['code'].get('dirty') else ''}, {res['hardware']['cpu']}, "
             f"{res['hardware']['cores']} cores shared). {len(clips)} clips, the first {res['frames']} frames of "
             f"each ({res['summary'][0]['frames']} frames in all), {res['substeps']} substeps per frame."), ""]
    lines += tables(res)
    fits = [v for r in res["rows"] if r.get("foot_fit") for v in r["foot_fit"].values()]
    if fits:
        lines += ["", (f"The refit over these clips: tilt {min(f['tilt_deg'] for f in fits):.1f}-"
                  f"{max(f['tilt_deg'] for f in fits):.1f} deg, shift {min(f['shift_mm'] for f in fits):.1f}-"
                  f"{max(f['shift_mm'] for f in fits):.1f} mm per collider.")]
    lines += ["", ("Smallest bound at which each row meets the replay target's numbers (clip success >= 95 %, "
              "MPJPE <= 40 mm), and its external wrench:"), ""]
    for key in dict.fromkeys((s["controller"], s["feet"]) for s in res["summary"]):
        ok = [s for s in res["summary"] if (s["controller"], s["feet"]) == key and s["clip_success"] >= 0.95
              and s["mpjpe_mm"] <= 40]
        s = min(ok, key=lambda s: s["bound"]) if ok else None
        lines.append(f"- {LABELS.get(key, ' '.join(key))}: " + (
            "none of the bounds." if s is None else
            f"{s['bound']:g} m g ({100 * s['clip_success']:.0f} %, {s['mpjpe_mm']:.1f} mm), the external wrench "
            f"above 5 % of m g in {100 * s['external_wrench']['outside_push']['share_above']:.0f} % of the steps"
            + (": the target (no external wrench) is not met." if s["bound"] > 0 else ": met.")))
    assisted = [100 * s["external_wrench"]["outside_push"]["share_above"] for s in res["summary"] if s["bound"] > 0]
    if assisted:
        lines += ["", (f"With an assist (bound > 0) the external wrench is above 5 % of m g in {min(assisted):.0f}-"
                  f"{max(assisted):.0f} % of the steps, in every row.")]
    cost = {}
    for s in res["summary"]:
        cost.setdefault(s["controller"], []).append(s["controller_ms"] * res["substeps"])
    lines += ["", f"Controller cost per frame ({res['substeps']} substeps, mean over the rows): " + ", ".join(
        f"{LABELS.get((c, 'refit'), c).split(',')[0]} {np.mean(v):.2f} ms" for c, v in cost.items()) + "."]
    if best is not None:
        lines += ["", f"At bound 0 (no external wrench) the best row is "
                  f"{LABELS.get((best['controller'], best['feet']), best['controller'])}: "
                  f"{100 * best['clip_success']:.0f} % / {best['mpjpe_mm']:.1f} mm / {best['resets']} reset frames; "
                  + ("the replay target's numbers are met on these clips." if best["clip_success"] >= 0.95
                     and best["mpjpe_mm"] <= 40 else "the replay target is not met.")]
    return lines + ["", DOC_END]


def write_doc(path: Path, block: list[str]) -> None:
    """Replace the generated block (between ``DOC_BEGIN`` and ``DOC_END``) of ``path``."""
    text = path.read_text()
    if DOC_BEGIN not in text or DOC_END not in text:
        raise SystemExit(f"{path}: no '{DOC_BEGIN}' ... '{DOC_END}' block to replace")
    head, rest = text.split(DOC_BEGIN, 1)
    path.write_text(head + "\n".join(block) + rest.split(DOC_END, 1)[1])


# ---------------------------------------------------------------------------------------------- command
def simbicon_params(items, base=None, flag: str = "--simbicon"):
    """``SimbiconParams`` (or ``base``'s dataclass) with KEY=VALUE overrides (bool fields: True / False; str
    fields as given)."""
    base, kw = base or SimbiconParams(), {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not hasattr(base, key):
            raise SystemExit(f"controller_study.py: {flag} {item!r}: not a {type(base).__name__} KEY=VALUE")
        kind = type(getattr(base, key))
        if kind is bool:
            if value not in ("True", "False"):
                raise SystemExit(f"controller_study.py: {flag} {item!r}: True or False")
            kw[key] = value == "True"
        else:
            kw[key] = kind(value)
    return replace(base, **kw)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None, help="prepared dataset (read only)")
    ap.add_argument("--clips", nargs="+", default=list(VAL_CLIPS))
    ap.add_argument("--frames", type=int, default=600, help="first N frames of each clip")
    ap.add_argument("--bounds", type=float, nargs="+", default=list(BOUNDS), help="root bounds, body weights")
    ap.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    ap.add_argument("--fit-feet", action="store_true", help="the replay's foot refit (SimulateConfig.fit_feet)")
    ap.add_argument("--also-shipped", nargs="*", choices=CONTROLLERS, default=[],
                    help="these controllers also on the built (shipped) feet")
    ap.add_argument("--retarget-cache", default=None, help="folder keeping each clip's retargeting between runs")
    ap.add_argument("--json", default=None, help="output JSON")
    ap.add_argument("--smoke", action="store_true", help="one synthetic clip, no retargeting fit: seconds")
    ap.add_argument("--work", default=None, help="smoke dataset folder (default: a temp dir)")
    ap.add_argument("--render", default=None, metavar="JSON", help="print the tables of a study's JSON, run nothing")
    ap.add_argument("--write-doc", default=None, metavar="MD", help="with --render: replace the generated block")
    ap.add_argument("--simbicon", nargs="*", default=[], metavar="KEY=VALUE",
                    help="override SimbiconParams fields (research_controllers.py), e.g. cv=0.2 stance_touch=False")
    ap.add_argument("--mpc", nargs="*", default=[], metavar="KEY=VALUE",
                    help="override MPCConfig fields (pomp_jax/sim/mpc.py), e.g. samples=64 horizon=12")
    ap.add_argument("--mpc-bounds", type=float, nargs="+", default=None,
                    help="run the MPC only at these of --bounds (its assisted rollouts cost about 2x)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.render:
        res = json.loads(Path(args.render).read_text())
        block = doc_section(res)
        print("\n".join(block))
        if args.write_doc:
            write_doc(Path(args.write_doc), block)
        return res
    sim_cfg = ASSISTED_PD                  # the PD rows' replay; run_mpc gives the MPC its own plant
    if args.smoke:
        from pomp_jax.eval.smoke import smoke_dataset

        ds = smoke_dataset(Path(args.work or tempfile.mkdtemp(prefix="pomp-smoke-")))
        # no retargeting fit; 8 substeps at 30 fps: the real replay's 4.2 ms physics step (60 fps x 4)
        sim_cfg = replace(ASSISTED_PD, retarget_steps=0, substeps=8)
        if args.clips == list(VAL_CLIPS):
            args.clips = [n for n in ds.clip_names() if n.startswith("walk_")][:1]
    elif args.dataset is None:
        raise SystemExit("controller_study.py: give --dataset DATASET (or --smoke)")
    else:
        ds = PreparedDataset(args.dataset)
    runs = plan(args.controllers, args.fit_feet, args.also_shipped)
    sb = simbicon_params(args.simbicon)
    mp = simbicon_params(args.mpc, MPCConfig(), "--mpc")
    if args.smoke and not args.mpc:
        mp = replace(mp, samples=4, horizon=4, knots=2)      # a tiny setting: the smoke run stays seconds
    t0 = time.perf_counter()
    rows, wrenches = study(ds, args.clips, args.frames, args.bounds, runs, sim_cfg,
                           Path(args.retarget_cache) if args.retarget_cache else None, not args.no_progress, sb, mp,
                           args.mpc_bounds)
    out = Path(args.json) if args.json else None
    res = {"experiment": "controller_study", **run_record(args, argv, "controller_study.py"),
           "random": "none but the MPC's noise, seeded (MPCConfig.seed): deterministic", "dataset": str(ds.path), "clips": list(args.clips),
           "frames": args.frames, "bounds": list(args.bounds), "plan": [list(r) for r in runs],
           "substeps": sim_cfg.substeps, "simulate_config": asdict(sim_cfg),
           "id_nnls_params": asdict(IDNNLSParams()), "mjid_params": asdict(MJIDParams()),
           "simbicon_params": asdict(sb), "mpc_params": asdict(mp),
           "seconds": time.perf_counter() - t0, "json": str(out.resolve().relative_to(REPO)) if out and
           out.resolve().is_relative_to(REPO) else str(out), "summary": summarise(rows, wrenches), "rows": rows}
    print("\n".join(tables(res)))
    write_json(res, out, echo=False)
    return res


if __name__ == "__main__":
    main()

"""``pomp eval CHECKPOINT DATASET``: generate motion for a split's controls and measure it (docs/metrics.md).

For each evaluated clip of the split (``characters`` of them, evenly spread, one character each, all in one
vmapped rollout):

- **controls** from the clip (``clip_controls``): the desired velocity at frame t is the root's mean
  horizontal velocity over the next ``horizon_s`` seconds, the desired facing the clip's heading
  ``horizon_s`` ahead, and the gait / style one-hots are the clip's labels. Every character starts in the
  rest pose at the origin facing the clip's initial heading; the clip's root path is moved to start there
  too (controls are velocities, so this changes nothing but makes the terrain the same for everyone).
- **generation** (``generate``): POMP and POMP-MoE run the closed loop ``pomp_jax.loop`` (with or without
  the dynamic module and the phase module); PFNN runs a kinematic autoregressive rollout of the same loop
  structure (``pfnn_rollout``), since the baseline has no dynamic module.
- **metrics** over the frames after ``warmup_s`` (the rest-pose start is a transient) and before the clip's
  end: MANN foot skating (m/s), penetration and floating against the terrain, FMD of 1 s windows embedded by
  the ``pomp fmd-encoder`` network against the split's real windows, the root path error against the clip
  (m), with dynamics the tracking of the kinematic target by the simulated body (MPJPE mm, PHC success) and
  the number of simulator resets, the runtime per frame and the parameter count. The same skating /
  penetration / floating on the split's mocap are reported as the ``mocap`` reference row.

PFNN's scalar phase in the rollout: with a ``pae`` checkpoint the angle of the dominant channel (largest
running mean amplitude) of p_{i-1}, the phase the model itself predicted one frame earlier; with a
``contacts`` checkpoint a causal version of ``kinematic.data.pfnn_phase_from_contacts``: at a touch-down
of the left (right) foot of the generated pose the phase jumps to the next 0 (pi) and its rate becomes the
last event interval's, in between it advances at that rate (first rate: one cycle per second).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import DatasetError, PompInputError

Array = jax.Array
TWO_PI = 2.0 * np.pi
MODELS_WITH_LOOP = ("pomp", "pomp-moe")


# ------------------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class EvalConfig:
    """What ``pomp eval`` runs. frames: rollout length per character (clips shorter are masked after their
    end; None: the longest evaluated clip, capped at 600). characters: clips evaluated (None: all of the
    split). horizon_s: look-ahead of the controls. warmup_s: frames excluded from the metrics at the start.
    terrain: a ``sim.terrain`` kind ("flat" = no terrain). repeats: timed rollouts for the runtime.
    phase_smoothing: the loop's ``LoopConfig.phase_smoothing`` for POMP / POMP-MoE (None: the loop's default;
    0: the paper's unfiltered phase encoding module)."""

    split: str = "test"
    frames: int | None = None
    characters: int | None = None
    use_dynamics: bool = False
    use_phase_module: bool = True
    seed: int = 0
    horizon_s: float = 0.5
    warmup_s: float = 1.0
    terrain: str = "flat"
    terrain_seed: int = 0
    repeats: int = 1
    substeps: int | None = None         # None: the dataset's simulate stage's (dataset_sim)
    stride_seconds: float = 0.25
    penetration_tolerance: float = 0.01
    floating_tolerance: float = 0.05
    style: int | None = None            # force every character's style label (style reproduction)
    physics: str = "mujoco"             # with use_dynamics: "mujoco" (realtime.HostLoop) or "mjx" (jitted scan)
    phase_smoothing: float | None = None

    def __post_init__(self) -> None:
        if self.frames is not None and self.frames < 2:
            raise PompInputError(f"frames={self.frames}; expected >= 2", field="frames")
        if self.characters is not None and self.characters < 1:
            raise PompInputError(f"characters={self.characters}; expected >= 1", field="characters")
        if self.physics not in ("mujoco", "mjx"):
            raise PompInputError(f"physics={self.physics!r}; expected 'mujoco' or 'mjx'", field="physics")
        if self.horizon_s < 0 or self.warmup_s < 0 or self.repeats < 1:
            raise PompInputError("horizon_s and warmup_s must be >= 0, repeats >= 1", field="horizon_s")
        if self.phase_smoothing is not None and not 0.0 <= self.phase_smoothing < 1.0:
            raise PompInputError(f"phase_smoothing={self.phase_smoothing}; expected in [0, 1)",
                                 field="phase_smoothing")


# ------------------------------------------------------------------------------------------- generator
@dataclass(frozen=True)
class PFNNSpec:
    """Static (hashable) part of the PFNN rollout: phase mode ("pae" | "contacts"), the foot joints, which
    are left, and their standing heights (metres) for the contact-phase estimator."""

    mode: str
    feet: tuple[int, ...]
    feet_left: tuple[bool, ...]
    foot_rest: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class Generator:
    """A loaded model ready to roll out: kind ("pomp" | "pomp-moe" | "pfnn"), the LoopModels (for PFNN:
    built by ``loop.make_models`` with the PFNN parameters and config, kinematic only), the checkpoint meta,
    the trainable parameter count and (PFNN) the ``PFNNSpec``."""

    kind: str
    models: object
    meta: dict
    n_params: int
    pfnn: PFNNSpec | None = None

    @property
    def pfnn_phase(self) -> str | None:
        return None if self.pfnn is None else self.pfnn.mode


def _masked_norm(meta: dict) -> dict:
    """The checkpoint's normalisation with inputs trained as zeros (phase / impulses) masked (x_std = inf,
    as ``loop.load_models``)."""
    norm, lay = dict(meta["normalisation"]), meta["layout"]
    pairs = meta.get("pairs", {})
    x_std = np.array(norm["x_std"], np.float32)
    for k, src in (("phase_in", pairs.get("phase")), ("impulses", pairs.get("impulses"))):
        if src == "zeros":
            x_std[lay.x_slices[k]] = np.inf
    norm["x_std"] = x_std
    return norm


def dataset_character(ds):
    """The dataset's simulated character: bone lengths and standing pose of its reference clip (frame 0 of
    the walk ``pomp simulate`` uses; ``sim.replay.choose_reference_clip``)."""
    from pomp_jax.sim.character import build_character
    from pomp_jax.sim.replay import choose_reference_clip

    stage = ds.manifest.get("stages", {}).get("simulate", {}).get("config", {})
    ref = ds.clip(choose_reference_clip(ds, stage.get("reference_clip")), ["local_rotations", "local_translations"])
    sk = ds.skeleton().replace(offsets=np.asarray(ref["local_translations"][0], np.float64))
    return build_character(sk, ref_rotations=np.asarray(ref["local_rotations"][0], np.float64))


def dataset_sim(ds, terrain=None, substeps: int | None = None, root_bound: float | None = None):
    """A ``sim.step.Sim`` for the dataset's character (bone lengths and standing pose of its reference clip,
    the walk ``pomp simulate`` uses), on ``terrain`` (None: flat plane), at the dataset's fps, with the
    simulate stage's substeps and residual root bound (``model.json`` of a packed model holds the same):
    the simulator the model's training data came from, with its floor as far below the dataset's ground as
    the replay put it (``replay.stage_ground_offset``). substeps / root_bound override them."""
    from pomp_jax.sim.pd import PDConfig
    from pomp_jax.sim.replay import character_mass, root_bounded_pd, SimulateConfig
    from pomp_jax.sim.scene import build_model
    from pomp_jax.sim.step import SimConfig, make_sim

    stage = ds.manifest.get("stages", {}).get("simulate", {}).get("config", {})
    substeps = int(stage.get("substeps", SimulateConfig.substeps)) if substeps is None else int(substeps)
    root_bound = float(stage.get("root_bound", SimulateConfig.root_bound)) if root_bound is None else root_bound
    ch = dataset_character(ds)
    pd = root_bounded_pd(PDConfig(), character_mass(build_model(ch)), ch.height, root_bound)
    return make_sim(ch, terrain, SimConfig(fps=float(ds.fps), substeps=substeps, pd=pd,
                                           ground_offset=dataset_ground_offset(ds)))


def make_terrain_for(cfg: EvalConfig):
    """``sim.terrain.make_terrain`` of cfg.terrain (None for "flat")."""
    if cfg.terrain == "flat":
        return None
    from pomp_jax.sim.terrain import TerrainConfig, make_terrain

    return make_terrain(cfg.terrain_seed, TerrainConfig(kind=cfg.terrain))


def foot_rest_heights(ds, names: list[str]) -> np.ndarray:
    """Standing height (m) of each foot joint: the median over ``names`` of the clip's 5th percentile of
    the joint's height (the rest height ``features.motion_features`` uses for contacts)."""
    from pomp_jax.motion.features import foot_joints

    feet = foot_joints(ds.skeleton())
    per = []
    for n in names:
        c = ds.clip(n, ["positions"])
        per.append(np.percentile(np.asarray(c["positions"])[:, feet, 1], 5, axis=0))
    return np.median(np.asarray(per), axis=0)


def load_generator(checkpoint_path, ds, cfg: EvalConfig = EvalConfig(), *, pae_path=None, sim=None,
                   terrain=None, foot_rest: np.ndarray | None = None) -> Generator:
    """Load a ``pomp train`` checkpoint (POMP, POMP-MoE or PFNN) for rolling out on dataset ``ds``.

    POMP / POMP-MoE: ``loop.load_models`` (with ``sim`` when cfg.use_dynamics; ``pae_path`` default
    DATASET/models/pae_aligned.npz when cfg.use_phase_module and the file exists). PFNN: kinematic only.
    """
    from pomp_jax import loop as L
    from pomp_jax.kinematic.train import load_model, n_params
    from pomp_jax.motion.features import foot_joints, is_left

    params, kcfg, meta = load_model(checkpoint_path)
    kind = meta["model"]
    sk = ds.skeleton()
    if meta["layout"].num_joints != sk.num_joints:
        raise PompInputError(f"checkpoint has {meta['layout'].num_joints} joints, dataset {ds.path} has "
                             f"{sk.num_joints}", path=checkpoint_path)
    if kind in MODELS_WITH_LOOP:
        if cfg.use_dynamics and sim is None:
            sim = dataset_sim(ds, terrain, cfg.substeps)
        if pae_path is None and cfg.use_phase_module:
            from pomp_jax.phase.cli import default_model_path

            cand = default_model_path(ds.path, True)
            pae_path = cand if cand.exists() else None
        kw = {} if cfg.use_dynamics else {"skeleton": sk, "character": dataset_character(ds)}
        if cfg.phase_smoothing is not None:
            kw["phase_smoothing"] = float(cfg.phase_smoothing)
        models = L.load_models(checkpoint_path, pae_path, sim=sim if cfg.use_dynamics else None, terrain=terrain,
                               fps=float(ds.fps), use_dynamics=cfg.use_dynamics,
                               use_phase_module=cfg.use_phase_module and pae_path is not None, **kw)
        return Generator(kind, models, meta, n_params(kind, params))
    from pomp_jax.motion.canonical import root_joint

    models = L.make_models(params, kcfg, _masked_norm(meta), meta["layout"], fps=float(ds.fps), skeleton=sk,
                           terrain=terrain, use_dynamics=False, use_phase_module=False, root=root_joint(sk),
                           character=dataset_character(ds))
    feet = foot_joints(sk)
    rest = np.zeros(len(feet)) if foot_rest is None else np.asarray(foot_rest, np.float64)
    spec = PFNNSpec(meta["pairs"].get("pfnn_phase", "contacts"), tuple(int(f) for f in feet),
                    tuple(bool(is_left(sk.names[f])) for f in feet), tuple(float(v) for v in rest))
    return Generator(kind, models, meta, n_params(kind, params), spec)


# ------------------------------------------------------------------------------------------ PFNN rollout
class PFNNPhase(NamedTuple):
    """Scalar phase state of the PFNN rollout: phi () rad of frame i-1, rate () rad/frame, last () frame of
    the last touch-down (-1: none yet), last_phase () unwrapped phase there, prev (2,) left/right contact
    of frame i-1, amp (C,) running sum of the centre-sample amplitudes of p (dominant channel)."""

    phi: Array
    rate: Array
    last: Array
    last_phase: Array
    prev: Array
    amp: Array


class Rollout(NamedTuple):
    """Per frame (leading B, F): positions (J, 3) the fed-back (simulated, or kinematic) world joint
    positions; target (J, 3) the kinematic target's; root_pos (2,), root_yaw () the root frame;
    failed () bool simulator reset; pose_root (3,) / pose_rotations (J, 4) the fed-back Pose (canonical
    world root position, local rotations) the positions come from."""

    positions: Array
    target: Array
    root_pos: Array
    root_yaw: Array
    failed: Array
    pose_root: Array
    pose_rotations: Array


def _centre_amplitudes(layout, phase: Array) -> Array:
    s, c = layout.trajectory_samples, layout.phase_channels
    pe = phase.reshape(s, c, 2)[s // 2]
    return pe, jnp.sqrt(jnp.sum(pe * pe, axis=-1) + 1e-20)


def pfnn_step(spec: PFNNSpec, models, carry, controls_t):
    """One frame of PFNN (kinematic only), the structure of ``loop.pomp_step`` without the simulator and
    the PAE: x_i from the state (``loop.assemble_x``), y_i = PFNN(x_i, phase_{i-1}), target pose, the next
    state; then the scalar phase of frame i (module doc)."""
    from pomp_jax import loop as L
    from pomp_jax.kinematic.pfnn import pfnn_apply
    from pomp_jax.motion.layout import split

    state, ph = carry
    cfg = models.config
    lay = cfg.layout
    key, _ = jax.random.split(state.key)
    x = L.assemble_x(models, state, controls_t)
    xn = (x - models.norm["x_mean"]) / models.norm["x_std"]
    if spec.mode == "pae":
        pe, amp = _centre_amplitudes(lay, state.phase)
        amp_sum = ph.amp + amp
        k = jnp.argmax(amp_sum)
        scalar = jnp.mod(jnp.arctan2(pe[k, 1], pe[k, 0]), TWO_PI)
    else:
        amp_sum, scalar = ph.amp, ph.phi
    yn = pfnn_apply(models.kinematic, cfg.kinematic, xn[None], scalar[None])[0]
    yp = split(yn * models.norm["y_std"] + models.norm["y_mean"], lay.y_slices)
    d = yp["root_vel"]
    kin_pos, kin_yaw = L.advance_root(state.root_pos, state.root_yaw, d, cfg.fps)
    target = L.target_pose(cfg, yp, kin_pos, kin_yaw)
    gp = L._world_positions(models.skeleton, target, cfg.root)
    rpos, ryaw = gp[cfg.root, jnp.array([0, 2])], L.facing_yaw(gp, cfg.pairs)
    origin = jnp.stack([rpos[0], 0.0, rpos[1]])
    positions = L._rot3(gp - origin, -ryaw)
    velocities = L._rot3((gp - state.world_positions) * cfg.fps, -ryaw)
    phase = (L._phase_from_prediction(cfg, yp["phase_out"]) if spec.mode == "pae"
             else jnp.zeros_like(state.phase))
    kk = lay.trajectory_samples // 2
    hist_pos, hidx = L._ring_write(state.hist_pos, state.hist_idx, rpos)
    hist_yaw, _ = L._ring_write(state.hist_yaw, state.hist_idx, ryaw)
    new = state._replace(key=key, frame=state.frame + 1, root_pos=rpos, root_yaw=ryaw, root_vel=d,
                         positions=positions, velocities=velocities, world_positions=gp, phase=phase,
                         future_pos=rpos + L._rot2(yp["traj_pos"].reshape(kk, 2), ryaw),
                         future_dir=L._rot2(yp["traj_dir"].reshape(kk, 2), ryaw),
                         hist_pos=hist_pos, hist_yaw=hist_yaw, hist_idx=hidx)
    ph = _contact_phase_update(spec, ph._replace(amp=amp_sum), state, gp, cfg.fps)
    return (new, ph), Rollout(gp, gp, rpos, ryaw, jnp.zeros((), bool), target.root_pos, target.rotations)


def _contact_phase_update(spec: PFNNSpec, ph: PFNNPhase, state, gp: Array, fps: float) -> PFNNPhase:
    """Causal PFNN contact phase (module doc); contacts as ``features.motion_features`` (height under the
    standing height + 5 cm and horizontal speed under 0.6 m/s)."""
    from pomp_jax.motion.features import FeatureConfig

    fc = FeatureConfig()
    feet = np.asarray(spec.feet, np.int32)
    left = np.asarray(spec.feet_left, bool)
    h = gp[feet, 1]
    v = jnp.linalg.norm((gp[feet] - state.world_positions[feet])[:, jnp.array([0, 2])], axis=-1) * fps
    c = (h < jnp.asarray(spec.foot_rest, jnp.float32) + fc.contact_height_m) & (v < fc.contact_speed_mps)
    now = jnp.stack([jnp.any(c & left), jnp.any(c & ~left)])
    rising = now & ~ph.prev
    event = jnp.any(rising)
    target = jnp.where(rising[0], 0.0, jnp.pi)
    frame = state.frame.astype(jnp.float32)
    first = ph.last < 0
    step = jnp.mod(target - ph.last_phase, TWO_PI)
    step = jnp.where(step > 1e-6, step, TWO_PI)
    ev_phase = jnp.where(first, target, ph.last_phase + step)
    ev_rate = jnp.where(first, ph.rate, step / jnp.maximum(frame - ph.last, 1.0))
    return PFNNPhase(phi=jnp.where(event, jnp.mod(ev_phase, TWO_PI), jnp.mod(ph.phi + ph.rate, TWO_PI)),
                     rate=jnp.where(event, ev_rate, ph.rate), last=jnp.where(event, frame, ph.last),
                     last_phase=jnp.where(event, ev_phase, ph.last_phase), prev=now, amp=ph.amp)


def _pfnn_init_phase(models) -> PFNNPhase:
    c = models.config.layout.phase_channels
    return PFNNPhase(jnp.zeros(()), jnp.asarray(TWO_PI / models.config.fps, jnp.float32), jnp.asarray(-1.0),
                     jnp.zeros(()), jnp.zeros(2, bool), jnp.zeros(c))


def _loop_rollout(models, keys, start, yaw, controls) -> Rollout:
    from pomp_jax import loop as L

    init = L.batch_init(models, keys, start, yaw)
    _, out = L.batch_rollout(models, init, controls)
    return Rollout(out.sim_positions, out.target_positions, out.root_pos, out.root_yaw, out.failed,
                   out.sim_pose.root_pos, out.sim_pose.rotations)


def _pfnn_rollout(spec: PFNNSpec, models, keys, start, yaw, controls) -> Rollout:
    from pomp_jax import loop as L

    init = L.batch_init(models, keys, start, yaw)

    def one(s, c):
        _, out = jax.lax.scan(lambda cr, ct: pfnn_step(spec, models, cr, ct), (s, _pfnn_init_phase(models)), c)
        return out
    return jax.vmap(one)(init, controls)


# Module-level jits: every load of a model with the same static config and shapes reuses one compilation.
loop_rollout_jit = jax.jit(_loop_rollout)
pfnn_rollout_jit = jax.jit(_pfnn_rollout, static_argnums=0)


def _host_rollout(models, keys, start, yaw, controls) -> Rollout:
    """``_loop_rollout`` with C MuJoCo between the jitted network stages (``pomp_jax.realtime``)."""
    from pomp_jax.realtime import HostLoop

    host = HostLoop(models, int(keys.shape[0]))
    _, out = host.rollout(host.init(keys, start, yaw), controls)
    return Rollout(out.sim_positions, out.target_positions, out.root_pos, out.root_yaw, out.failed,
                   out.sim_pose.root_pos, out.sim_pose.rotations)


def make_rollout_fn(gen: Generator, physics: str = "mujoco"):
    """``f(models, keys (B, 2), start_xz (B, 2), yaw (B,), controls (B, F, ...)) -> Rollout`` (jitted; with the
    dynamic module and ``physics="mujoco"`` the host loop of ``pomp_jax.realtime``)."""
    if gen.kind in MODELS_WITH_LOOP:
        if gen.models.config.use_dynamics and physics == "mujoco":
            return _host_rollout
        return loop_rollout_jit
    return lambda *a: pfnn_rollout_jit(gen.pfnn, *a)


# ----------------------------------------------------------------------------------------------- controls
@dataclass
class ClipBatch:
    """Controls and references of B clips padded to F frames. controls: ``controls.Controls`` (B, F, ...);
    mask (B, F) frames inside the clip; root (B, F, 2) the clip's root path moved to start at the origin;
    yaw0 (B,) initial heading; names; world (B, F, J, 3) the clip's world joint positions, moved likewise."""

    names: list[str]
    controls: object
    mask: np.ndarray
    root: np.ndarray
    yaw0: np.ndarray
    world: np.ndarray
    fps: float


def clip_world_positions(clip: dict) -> np.ndarray:
    """World joint positions (F, J, 3) from a prepared clip's root-frame ``positions``, ``root_position`` and
    ``root_yaw`` (the inverse of ``features.motion_features``)."""
    from pomp_jax.motion.features import rotate_y

    yaw = np.asarray(clip["root_yaw"], np.float64)
    ground = np.asarray(clip["root_position"], np.float64) * np.array([1.0, 0.0, 1.0])
    return rotate_y(np.asarray(clip["positions"], np.float64), yaw[:, None]) + ground[:, None]


def replay_world(ds, batch: ClipBatch) -> np.ndarray | None:
    """World joint positions (B, F, J, 3) of ``pomp simulate``'s replay of each clip of ``batch`` (the
    simulator tracking the mocap: the dataset's ``sim_positions`` slot), laid on the mocap's root path and
    heading and moved / padded as ``batch.world``; None when a clip has no replay. The simulated root is
    within the replay's tracking error (~2 cm) of the mocap's, so the foot speeds differ from the replay's own
    by that error's rate of change only. A reference row: what the simulator makes of the real motion."""
    b, f = batch.mask.shape
    out = np.zeros_like(batch.world)
    for i, name in enumerate(batch.names):
        if "sim_positions" not in ds.array_names(name):
            return None
        c = ds.clip(name, ["sim_positions", "root_position", "root_yaw"])
        w = clip_world_positions({**c, "positions": c["sim_positions"]})
        rp = np.asarray(c["root_position"], np.float64)[0]
        w[..., 0] -= rp[0]
        w[..., 2] -= rp[2]
        a = np.minimum(np.arange(f), len(w) - 1)
        out[i] = w[a]
    return out


def clip_rotations(ds, batch: ClipBatch) -> np.ndarray:
    """Local joint rotations (B, F, J, 4) of the clips of ``batch`` (the dataset's ``local_rotations``),
    padded as ``batch.world``: with the root joint's world position in ``batch.world`` they are the mocap's
    Poses."""
    b, f = batch.mask.shape
    out = None
    for i, name in enumerate(batch.names):
        r = np.asarray(ds.clip(name, ["local_rotations"])["local_rotations"], np.float64)
        if out is None:
            out = np.zeros((b, f) + r.shape[1:])
        out[i] = r[np.minimum(np.arange(f), len(r) - 1)]
    return out


def clip_controls(ds, names: list[str], frames: int | None, cfg: EvalConfig, layout) -> ClipBatch:
    """Controls of each clip (module doc), padded to ``frames`` (None: longest clip, capped at 600)."""
    from pomp_jax.controls import Controls

    fps = float(ds.fps)
    clips = [ds.clip(n, ["positions", "root_position", "root_yaw", "content", "style"]) for n in names]
    lens = [len(c["root_yaw"]) for c in clips]
    f = min(max(lens), 600) if frames is None else int(frames)
    hz = max(1, int(round(cfg.horizon_s * fps)))
    b = len(names)
    vel = np.zeros((b, f, 2), np.float32)
    fac = np.zeros((b, f, 2), np.float32)
    gait = np.zeros((b, f, layout.n_gait), np.float32)
    style = np.zeros((b, f, layout.n_style), np.float32)
    mask = np.zeros((b, f), bool)
    root = np.zeros((b, f, 2), np.float32)
    world = np.zeros((b, f, layout.num_joints, 3), np.float32)
    yaw0 = np.zeros(b, np.float32)
    for i, c in enumerate(clips):
        n = min(lens[i], f)
        rp = np.asarray(c["root_position"], np.float64)[:, [0, 2]]
        yaw = np.asarray(c["root_yaw"], np.float64)
        t = np.arange(f)
        a = np.minimum(t, lens[i] - 1)
        ahead = np.minimum(a + hz, lens[i] - 1)
        dt = np.maximum(ahead - a, 1) / fps
        v = (rp[ahead] - rp[a]) / dt[:, None]
        v[t >= lens[i] - 1] = 0.0
        vel[i] = v
        fac[i] = np.stack([np.sin(yaw[ahead]), np.cos(yaw[ahead])], axis=-1)
        content, sty = np.asarray(c["content"])[a], np.asarray(c["style"])[a]
        if layout.n_gait:
            ok = content >= 0
            gait[i, np.flatnonzero(ok), content[ok]] = 1.0
        if layout.n_style:
            if cfg.style is not None:
                style[i, :, cfg.style] = 1.0
            else:
                ok = sty >= 0
                style[i, np.flatnonzero(ok), sty[ok]] = 1.0
        mask[i, :n] = True
        root[i] = rp[a] - rp[0]
        w = clip_world_positions(c)
        w[..., 0] -= rp[0, 0]
        w[..., 2] -= rp[0, 1]
        world[i] = w[a]
        yaw0[i] = yaw[0]
    return ClipBatch(list(names), Controls(vel, fac, gait, style), mask, root, yaw0, world, fps)


# ------------------------------------------------------------------------------------------------ metrics
FOOT_COLLIDER = re.compile(r"foot|toe|ankle|heel", re.IGNORECASE)


def _feet_terrain(terrain, feet_xyz: np.ndarray) -> np.ndarray | None:
    """Terrain height (B, F, n_feet) under each foot, or None on flat ground."""
    if terrain is None or terrain.flat:
        return None
    from pomp_jax.sim.terrain import height_at

    return np.asarray(height_at(terrain, jnp.asarray(feet_xyz[..., [0, 2]])), np.float32)


def foot_metrics(world: np.ndarray, mask: np.ndarray, fps: float, feet: list[int], foot_rest: np.ndarray,
                 heel: np.ndarray, terrain=None, penetration_tolerance: float = 0.01,
                 floating_tolerance: float = 0.05) -> dict[str, float]:
    """Foot skating (m/s), penetration (ratio, mean/max depth m) and floating (ratio) of (B, F, J, 3) world
    positions over the ``mask`` (B, F) frames; per-clip values averaged over clips. Heights are measured
    above each foot joint's standing height ``foot_rest`` (n_feet,), over the terrain when given; H = 3.3 cm
    for heels/ankles (``heel`` True), 2.5 cm for toes. Floating: a foot slower than 0.6 m/s horizontally
    (the dataset's contact speed) more than ``floating_tolerance`` above its standing height."""
    from pomp_jax.eval import metrics as M
    from pomp_jax.motion.features import FeatureConfig

    fp = np.asarray(world, np.float32)[:, :, feet]
    th = _feet_terrain(terrain, fp)
    thr = np.where(heel, M.HEEL_HEIGHT_THRESHOLD, M.TOE_HEIGHT_THRESHOLD).astype(np.float32)
    off = np.asarray(foot_rest, np.float32)
    skate = M.foot_skating_batch(fp, fps, mask=mask, terrain_height=th, height_threshold=thr,
                                 foot_height_offset=off)
    pen = M.penetration_batch(fp, mask=mask, terrain_height=th, tolerance=penetration_tolerance,
                              foot_height_offset=off)
    speed = np.zeros(fp.shape[:3], np.float32)
    speed[:, 1:] = np.linalg.norm(np.diff(fp[..., [0, 2]], axis=1), axis=-1) * fps
    speed[:, 0] = speed[:, 1]
    planted = speed < FeatureConfig().contact_speed_mps
    flo = M.floating_batch(fp, planted, mask=mask, terrain_height=th, tolerance=floating_tolerance,
                           foot_height_offset=off)
    return {"foot_skating": float(np.mean(skate)), "penetration": float(np.mean(pen.ratio)),
            "penetration_mean_depth_m": float(np.mean(pen.mean_depth)),
            "penetration_max_depth_m": float(np.max(pen.max_depth)), "floating": float(np.mean(flo))}


def foot_collider_clearance(character, ground_offset: float, root: np.ndarray, rotations: np.ndarray,
                            terrain=None) -> np.ndarray:
    """Height (m) of the lowest point of each of the character's foot colliders above the terrain, per frame
    (..., n_colliders), for poses root (..., 3) / rotations (..., J, 4) in the dataset's frame: each pose
    placed in the simulator's world as the closed loop places it (``pose.PoseMap.height_offset`` =
    ``ground_offset``), C MuJoCo kinematics, and for a box collider the lowest of its 8 corners against the
    terrain under that corner (a box beside a step is measured where it is, not at its centre); capsules and
    spheres against the terrain under their centre. The same measure for every model: a kinematic pose is
    dressed in the simulated character's colliders."""
    from dataclasses import replace as dc_replace

    import jax.numpy as jnp
    import mujoco

    from pomp_jax.sim.pose import make_pose_map, poses_to_qpos_np
    from pomp_jax.sim.scene import build_model
    from pomp_jax.sim.terrain import height_at

    model = build_model(character)
    pm = dc_replace(make_pose_map(character, model), height_offset=float(ground_offset))
    feet = [n for n in character.colliders if FOOT_COLLIDER.search(n)]
    if not feet:
        raise PompInputError(f"no foot collider among {list(character.colliders)}", field="colliders")
    geoms = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "c_" + n) for n in feet])
    lead = np.shape(root)[:-1]
    q = poses_to_qpos_np(pm, np.reshape(root, (-1, 3)), np.reshape(rotations, (-1,) + np.shape(rotations)[-2:]))
    size, typ = model.geom_size[geoms], model.geom_type[geoms]
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], np.float64)   # (8, 3)
    box = typ == mujoco.mjtGeom.mjGEOM_BOX
    cap = typ == mujoco.mjtGeom.mjGEOM_CAPSULE
    # points per collider and frame: a box's 8 corners; a capsule / sphere's centre lowered to its lowest point
    pts = np.empty((len(q), len(geoms), 8, 3))
    d = mujoco.MjData(model)
    for i, qi in enumerate(q):
        d.qpos[:] = qi
        mujoco.mj_kinematics(model, d)
        xm = d.geom_xmat[geoms].reshape(-1, 3, 3)
        for k, g in enumerate(geoms):
            if box[k]:
                pts[i, k] = d.geom_xpos[g] + (signs * size[k]) @ xm[k].T
            else:
                pts[i, k] = d.geom_xpos[g]
                pts[i, k, :, 2] -= size[k, 0] + (abs(xm[k, 2, 2]) * size[k, 1] if cap[k] else 0.0)
    z = pts[..., 2]                                                        # MuJoCo z = canonical y
    if terrain is not None and not terrain.flat:                          # MuJoCo (x, y) = canonical (z, x)
        xz = pts[..., [1, 0]].reshape(-1, 2)
        z = z - np.asarray(height_at(terrain, jnp.asarray(xz, jnp.float32)), np.float64).reshape(z.shape)
    return z.min(axis=-1).reshape(lead + (len(geoms),))


def dataset_ground_offset(ds) -> float:
    """The simulator floor's depth below the dataset's ground that ``pomp simulate`` replayed ``ds`` with
    (``replay.stage_ground_offset`` of its simulate stage; 0 without one)."""
    from pomp_jax.sim.replay import stage_ground_offset

    return stage_ground_offset(ds.manifest.get("stages", {}).get("simulate"))


def collider_penetration(models, ds, root: np.ndarray, rotations: np.ndarray, mask: np.ndarray, terrain=None,
                         tolerance: float = 0.01, log=print) -> dict:
    """``collider_metrics`` of poses root (B, F, 3) / rotations (B, F, J, 4) dressed in the simulated
    character's foot colliders: the loop's simulator's character and floor (``models.sim``), else the
    dataset's character (``dataset_character``) on the replay's floor (``dataset_ground_offset``). A character
    without foot colliders gets None values (logged). Adds ``collider_ground_offset_m``."""
    if models.sim is not None:
        character, offset = models.sim.meta.character, models.sim.meta.pose_map.height_offset
    else:
        character, offset = dataset_character(ds), dataset_ground_offset(ds)
    out = {"collider_ground_offset_m": float(offset)}
    if not any(FOOT_COLLIDER.search(n) for n in character.colliders):
        log(f"no foot collider among {list(character.colliders)}: collider penetration not measured")
        return {**out, "collider_penetration": None, "collider_penetration_mean_depth_m": None}
    clear = foot_collider_clearance(character, offset, root, rotations, terrain)
    return {**out, **collider_metrics(clear, mask, tolerance)}


def collider_metrics(clear: np.ndarray, mask: np.ndarray, tolerance: float = 0.01) -> dict[str, float]:
    """Collider penetration from ``foot_collider_clearance`` (B, F, n): share of the ``mask`` frames with
    some foot collider more than ``tolerance`` m below the surface (mean over clips), and the mean depth (m)
    of those samples."""
    depth = -np.asarray(clear, np.float64)
    pen = (depth > tolerance) & np.asarray(mask, bool)[..., None]
    frames = np.any(pen, axis=-1)
    per_clip = frames.sum(1) / np.maximum(np.asarray(mask, bool).sum(1), 1)
    return {"collider_penetration": float(np.mean(per_clip)),
            "collider_penetration_mean_depth_m": float(depth[pen].mean()) if pen.any() else 0.0}


def motion_windows(world: np.ndarray, mask: np.ndarray, fps: float, root: int, pairs, window: int,
                   stride: int, smoothing_s: float, joints: tuple[int, ...] | list[int] | None = None
                   ) -> np.ndarray:
    """FMD encoder windows (N, window, 6 J') of generated world positions (B, F, J, 3): the dataset's
    root-frame positions / velocities (facing smoothed as in ``features.motion_features``) of the ``joints``
    (all when None or empty; the encoder's ``cfg.joints``), windows every ``stride`` frames lying wholly
    inside ``mask``."""
    from pomp_jax.eval.fmd_encoder import root_frame_features
    from pomp_jax.motion.features import facing_directions

    out = []
    for w, m in zip(np.asarray(world, np.float64), np.asarray(mask, bool)):
        idx = np.flatnonzero(m)
        if len(idx) < window:
            continue
        a, b = idx[0], idx[-1] + 1
        gp = w[a:b]
        facing = facing_directions(gp, list(pairs), fps, smoothing_s)
        feats = root_frame_features(gp, np.arctan2(facing[:, 0], facing[:, 2]), fps, root)
        if joints:
            n_j = gp.shape[1]
            cols = (3 * np.asarray(joints)[:, None] + np.arange(3)).reshape(-1)
            feats = feats[:, np.concatenate([cols, 3 * n_j + cols])]
        starts = np.arange(0, len(gp) - window + 1, stride)
        out.append(feats[starts[:, None] + np.arange(window)[None]])
    if not out:
        return np.zeros((0, window, (len(joints) if joints else world.shape[2]) * 6), np.float32)
    return np.concatenate(out).astype(np.float32)


@dataclass
class FMDScorer:
    """A loaded FMD encoder with the real windows' features of a split (``real``) cached."""

    params: dict
    cfg: object
    window: int
    stride: int
    real: np.ndarray
    path: str
    joints: tuple[int, ...] = ()

    def embed(self, windows: np.ndarray) -> np.ndarray:
        from pomp_jax.eval.fmd_encoder import embed_in_batches

        return np.asarray(embed_in_batches(self.params, self.cfg, jnp.asarray(windows)))

    def score(self, windows: np.ndarray) -> float | None:
        from pomp_jax.eval.metrics import fmd

        if len(windows) < 2:
            return None
        return float(fmd(jnp.asarray(self.embed(windows)), jnp.asarray(self.real)))

    def predict_style(self, windows: np.ndarray) -> np.ndarray:
        from pomp_jax.eval.fmd_encoder import predict

        return np.concatenate([np.asarray(predict(self.params, self.cfg, jnp.asarray(windows[i:i + 256])))
                               for i in range(0, len(windows), 256)])


def load_fmd_scorer(path, ds, split: str, stride_seconds: float = 0.25) -> FMDScorer:
    """The encoder of ``pomp fmd-encoder`` and the features of ``split``'s real windows."""
    from pomp_jax.eval.fmd_encoder import dataset_windows, embed_in_batches, load_encoder, window_frames

    params, ecfg, _ = load_encoder(path)
    n_j = len(ds.skeleton().names)
    if ecfg.joints and max(ecfg.joints) >= n_j:
        raise PompInputError(f"encoder reads joints {list(ecfg.joints)}, the dataset's skeleton has {n_j}",
                             path=path, field="fmd_encoder_config.joints")
    real, _ = dataset_windows(ds, split, seconds=ecfg.window_seconds, stride_seconds=stride_seconds,
                              joints=ecfg.joints or None)
    if real.shape[2] != ecfg.in_dim:
        raise PompInputError(f"encoder expects {ecfg.in_dim} features per frame, dataset windows have "
                             f"{real.shape[2]}", path=path)
    feats = np.asarray(embed_in_batches(params, ecfg, jnp.asarray(real)))
    return FMDScorer(params, ecfg, window_frames(ds.fps, ecfg.window_seconds),
                     max(1, int(round(stride_seconds * ds.fps))), feats, str(path), tuple(ecfg.joints))


# ------------------------------------------------------------------------------------------------ evaluate
def _metric_mask(batch: ClipBatch, warmup_s: float) -> np.ndarray:
    m = batch.mask.copy()
    m[:, : int(round(warmup_s * batch.fps))] = False
    return m


def select_eval_clips(ds, split: str, characters: int | None, min_frames: int = 2) -> list[str]:
    """Evenly spread clips of ``split`` (``kinematic.data.select_clips``) at least ``min_frames`` long."""
    from pomp_jax.kinematic.data import select_clips

    names = [n for n in ds.clip_names(split) if int(ds.manifest["clips"][n]["frames"]) >= min_frames]
    if not names:
        raise DatasetError(f"no clip of split {split!r} with at least {min_frames} frames", path=ds.path)
    return select_clips(names, characters)


def run_generation(gen: Generator, batch: ClipBatch, cfg: EvalConfig) -> tuple[Rollout, dict]:
    """Roll out every clip of ``batch`` once (timed: compile + first call) and ``cfg.repeats`` more times
    for the runtime. Returns (Rollout as numpy, timing dict)."""
    from pomp_jax import loop as L
    from pomp_jax.eval.metrics import runtime_per_frame

    models = gen.models
    b, f = batch.mask.shape
    s0 = L.init_state(models, jax.random.PRNGKey(0))
    rest_yaw = float(s0.root_yaw) if models.config.anchor == "simulated" else 0.0
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), b)
    start = jnp.zeros((b, 2), jnp.float32)
    yaw = jnp.asarray(batch.yaw0 - rest_yaw, jnp.float32)
    controls = jax.tree_util.tree_map(jnp.asarray, batch.controls)
    fn = make_rollout_fn(gen, cfg.physics)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(models, keys, start, yaw, controls))
    first = time.perf_counter() - t0
    rt = runtime_per_frame(fn, models, keys, start, yaw, controls, frames_per_call=f, warmup=0,
                           repeats=cfg.repeats, jit=False)
    timing = {"compile_and_first_call_s": first, "runtime_ms": rt.median_ms,
              "runtime_ms_per_character": rt.median_ms / b, "runtime_repeats": rt.repeats,
              "characters_per_call": b, "device": rt.device}
    return jax.tree_util.tree_map(np.asarray, out), timing


def evaluate(checkpoint_path, dataset, cfg: EvalConfig = EvalConfig(), *, fmd_encoder=None, pae_path=None,
             scorer: FMDScorer | None = None, generator: Generator | None = None, log=print) -> dict:
    """Everything ``pomp eval`` reports, as a dict (module doc); entries starting with "_" are arrays
    (``_windows``: the generated FMD windows, ``_windows_mocap`` / ``_windows_replay`` those of the reference
    rows, ``_rollout``: the Rollout) left out by ``jsonable``.
    ``generator``: a loaded model to reuse (same terrain, dynamics and phase settings as ``cfg``), so that
    repeated evaluations (e.g. one per style label) share its compilation."""
    from pomp_jax.motion.dataset import PreparedDataset
    from pomp_jax.motion.features import FeatureConfig, foot_joints

    ds = dataset if hasattr(dataset, "clip_names") else PreparedDataset(dataset)
    terrain = make_terrain_for(cfg)
    names = select_eval_clips(ds, cfg.split, cfg.characters)
    rest = foot_rest_heights(ds, names)
    t0 = time.perf_counter()
    gen = generator or load_generator(checkpoint_path, ds, cfg, pae_path=pae_path, terrain=terrain, foot_rest=rest)
    terrain = gen.models.terrain
    load_s = time.perf_counter() - t0
    lay = gen.models.config.layout
    batch = clip_controls(ds, names, cfg.frames, cfg, lay)
    log(f"{gen.kind}: {len(names)} {cfg.split} clips x {batch.mask.shape[1]} frames at {ds.fps:g} fps, dynamics "
        f"{'on' if cfg.use_dynamics else 'off'}, phase module "
        f"{'on' if gen.models.config.use_phase_module else 'off'}, terrain {cfg.terrain}")
    out, timing = run_generation(gen, batch, cfg)
    mask = _metric_mask(batch, cfg.warmup_s)
    sk = ds.skeleton()
    feet = foot_joints(sk)
    heel = np.array([not any(k in sk.names[j].lower() for k in ("toe",)) for j in feet])
    fm = dict(fps=batch.fps, feet=feet, foot_rest=rest, heel=heel, terrain=terrain,
              penetration_tolerance=cfg.penetration_tolerance, floating_tolerance=cfg.floating_tolerance)
    res: dict = {"model": gen.kind, "checkpoint": str(checkpoint_path), "dataset": str(ds.path),
                 "config": asdict(cfg), "clips": len(names), "frames": int(batch.mask.shape[1]),
                 "metric_frames": int(mask.sum()), "fps": batch.fps, "n_params": gen.n_params,
                 "training_seed": (gen.meta.get("train_config") or {}).get("seed"),
                 "use_dynamics": bool(gen.models.config.use_dynamics),
                 "use_phase_module": bool(gen.models.config.use_phase_module),
                 "pairs": gen.meta.get("pairs"), "pfnn_phase": gen.pfnn_phase, "load_s": load_s, **timing}
    res.update(foot_metrics(out.positions, mask, **fm))
    err = np.linalg.norm(out.root_pos - batch.root, axis=-1)
    res["root_path_error_m"] = float(np.sum(err * mask) / max(mask.sum(), 1))
    if gen.models.config.use_dynamics:
        from pomp_jax.eval.metrics import tracking_summary

        sim_j = np.array([k != "above" for k in gen.models.sim.meta.character.kinds])
        ts = tracking_summary(jnp.asarray(out.positions), jnp.asarray(out.target), mask=jnp.asarray(mask),
                              joint_mask=jnp.asarray(sim_j))
        res.update({"success_rate": ts["success_rate"], "mpjpe_mm": ts["mpjpe_mm"],
                    "mpjpe_success_mm": ts["mpjpe_success_mm"], "resets": int(np.sum(out.failed & mask))})
    ref = foot_metrics(batch.world, mask, **fm)
    # foot colliders of the simulated character, dressed on every model's poses (and on the mocap's)
    from pomp_jax.motion.canonical import root_joint

    col = dict(mask=mask, terrain=terrain, tolerance=cfg.penetration_tolerance)
    res.update(collider_penetration(gen.models, ds, out.pose_root, out.pose_rotations, log=log, **col))
    mocap_col = collider_penetration(gen.models, ds, batch.world[:, :, root_joint(sk)], clip_rotations(ds, batch),
                                     log=lambda *_: None, **col)
    mocap_col.pop("collider_ground_offset_m")
    ref.update(mocap_col)
    res["mocap"] = ref
    replayed = replay_world(ds, batch)
    if replayed is not None:
        res["replay"] = foot_metrics(replayed, mask, **fm)
    if scorer is None and fmd_encoder is not None:
        scorer = load_fmd_scorer(fmd_encoder, ds, cfg.split, cfg.stride_seconds)
    if scorer is not None:
        from pomp_jax.motion.features import across_pairs, left_right_pairs

        pairs = across_pairs(sk, batch.world[0], left_right_pairs(list(sk.names)))
        smooth = float(ds.manifest["prepare_config"].get("features", {}).get(
            "facing_smoothing_s", FeatureConfig().facing_smoothing_s))
        win = motion_windows(out.positions, mask, batch.fps, root_joint(sk), pairs, scorer.window, scorer.stride,
                             smooth, scorer.joints)
        res["fmd"] = scorer.score(win)
        res["fmd_windows"] = int(len(win))
        res["fmd_encoder"] = scorer.path
        res["_windows_mocap"] = motion_windows(batch.world, mask, batch.fps, root_joint(sk), pairs,
                                               scorer.window, scorer.stride, smooth, scorer.joints)
        res["fmd_mocap"] = scorer.score(res["_windows_mocap"])
        if replayed is not None:
            res["_windows_replay"] = motion_windows(replayed, mask, batch.fps, root_joint(sk), pairs,
                                                    scorer.window, scorer.stride, smooth, scorer.joints)
            res["fmd_replay"] = scorer.score(res["_windows_replay"])
        res["_windows"] = win
    res["_rollout"] = out
    res["_mask"] = mask
    return res


# -------------------------------------------------------------------------------------------------- report
ROW_KEYS = ("fmd", "foot_skating", "penetration", "collider_penetration", "floating", "root_path_error_m", "success_rate", "mpjpe_mm",
            "runtime_ms", "n_params")
HEADERS = {"fmd": "FMD", "foot_skating": "skating (m/s)", "penetration": "penetration",
           "collider_penetration": "collider pen.", "floating": "floating",
           "root_path_error_m": "path err (m)", "success_rate": "track success", "mpjpe_mm": "track MPJPE (mm)",
           "runtime_ms": "ms/frame", "n_params": "params"}


def result_table(res: dict) -> str:
    """Markdown table: the model row, the mocap reference row and (datasets with ``pomp simulate``'s slots)
    the replayed mocap's row."""
    from pomp_jax.eval.metrics import format_param_count
    from pomp_jax.eval.report import markdown_table

    row = {k: res.get(k) for k in ROW_KEYS}
    row["n_params"] = format_param_count(res["n_params"])
    rows = {res["model"]: row, "mocap (same clips)": dict(res["mocap"], fmd=res.get("fmd_mocap"))}
    if res.get("replay") is not None:
        rows["replayed mocap (simulator)"] = dict(res["replay"], fmd=res.get("fmd_replay"))
    return markdown_table(rows, columns=list(ROW_KEYS), headers=HEADERS)


def jsonable(res: dict) -> dict:
    """The result without private entries (keys starting with _)."""
    return {k: v for k, v in res.items() if not k.startswith("_")}


# ----------------------------------------------------------------------------------------------------- CLI
def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="pomp train checkpoint (POMP, POMP-MoE or PFNN)")
    p.add_argument("dataset", help="prepared dataset folder the checkpoint was trained on")
    p.add_argument("--split", default="test")
    p.add_argument("--frames", type=int, default=None, help="frames per character (default: longest clip, <= 600)")
    p.add_argument("--characters", type=int, default=None, help="clips evaluated (default: the whole split)")
    p.add_argument("--dynamics", action="store_true", help="run the dynamic module (POMP)")
    p.add_argument("--physics", choices=("mujoco", "mjx"), default="mujoco",
                   help="with --dynamics: C MuJoCo between the jitted network stages (default; compiles in "
                        "seconds) or the all-MJX jitted loop (minutes of compile on a CPU)")
    p.add_argument("--no-phase-module", action="store_true", help="feed the predicted phase back (ablation)")
    p.add_argument("--phase-smoothing", type=float, default=None,
                   help="the loop's phase filter beta in [0, 1) (default: the loop's, 0.75; 0: the paper's "
                        "unfiltered phase encoding module)")
    p.add_argument("--pae", default=None, help="aligned-PAE model (default DATASET/models/pae_aligned.npz)")
    p.add_argument("--fmd-encoder", default=None,
                   help="pomp fmd-encoder checkpoint (default DATASET/models/fmd_encoder.npz if present)")
    p.add_argument("--terrain", default="flat", help="flat | slope | stairs | bumps | boxes")
    p.add_argument("--terrain-seed", type=int, default=0)
    p.add_argument("--warmup", type=float, default=1.0, help="seconds excluded at the start (default 1)")
    p.add_argument("--repeats", type=int, default=1, help="timed rollouts for the runtime (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON file to write")


def cmd_eval(args: argparse.Namespace) -> int:
    cfg = EvalConfig(split=args.split, frames=args.frames, characters=args.characters, use_dynamics=args.dynamics,
                     use_phase_module=not args.no_phase_module, seed=args.seed, warmup_s=args.warmup, physics=args.physics,
                     terrain=args.terrain, terrain_seed=args.terrain_seed, repeats=args.repeats,
                     phase_smoothing=args.phase_smoothing)
    enc = args.fmd_encoder
    if enc is None:
        cand = Path(args.dataset) / "models" / "fmd_encoder.npz"
        enc = cand if cand.exists() else None
    res = evaluate(args.checkpoint, args.dataset, cfg, fmd_encoder=enc, pae_path=args.pae)
    if enc is None:
        print("no FMD encoder (train one with `pomp fmd-encoder DATASET DATASET/models/fmd_encoder.npz` or "
              "pass --fmd-encoder): FMD not computed")
    print(result_table(res))
    print(f"compile + first rollout {res['compile_and_first_call_s']:.1f} s; {res['runtime_ms']:.2f} ms per frame "
          f"for {res['characters_per_call']} characters ({res['runtime_ms_per_character']:.3f} ms per character)")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(jsonable(res), indent=1))
        print(f"wrote {args.out}")
    return 0


__all__ = ["EvalConfig", "Generator", "Rollout", "ClipBatch", "FMDScorer", "load_generator", "dataset_sim",
           "make_terrain_for", "foot_rest_heights", "make_rollout_fn", "pfnn_step", "clip_controls",
           "clip_world_positions", "replay_world", "clip_rotations", "foot_collider_clearance", "collider_metrics",
           "collider_penetration", "dataset_ground_offset",
           "foot_metrics", "motion_windows", "load_fmd_scorer", "select_eval_clips",
           "run_generation", "evaluate", "result_table", "jsonable", "add_eval_arguments", "cmd_eval"]

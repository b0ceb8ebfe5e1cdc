"""The models ``pomp eval`` rolls out, loaded for a prepared dataset: POMP / POMP-MoE (the closed loop,
``pomp_jax.loop``) and PFNN (kinematic only), with the dataset's simulated character, floor and simulator."""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.eval.config import MODELS_WITH_LOOP, EvalConfig
from pomp_jax.kinematic.io import load_model, n_params
from pomp_jax.loop import load_models, make_models, mask_untrained_inputs, runs_phase_module
from pomp_jax.motion.canonical import root_joint
from pomp_jax.motion.features import foot_joints, is_left
from pomp_jax.phase.io import default_model_path
from pomp_jax.sim.character import build_character, character_mass
from pomp_jax.sim.dataset_sim import choose_reference_clip, closed_loop_root_bound, stage_ground_offset
from pomp_jax.sim.pd import PDConfig, root_bounded_pd
from pomp_jax.sim.replayer import SimulateConfig
from pomp_jax.sim.scene import build_model
from pomp_jax.sim.step import SimConfig, make_sim
from pomp_jax.sim.terrain import TerrainConfig, make_terrain


@dataclass(frozen=True)
class PFNNSpec:
    """Static (hashable) part of the PFNN rollout: phase mode ("pae" | "contacts"), the foot joints, which
    are left, and their standing heights (m) for the contact-phase estimator."""

    mode: str
    feet: tuple[int, ...]
    feet_left: tuple[bool, ...]
    foot_rest: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class Generator:
    """A loaded model ready to roll out: kind ("pomp" | "pomp-moe" | "pfnn"), the LoopModels (for PFNN:
    built by ``loop.make_models`` with the PFNN parameters and config, kinematic only), the checkpoint meta,
    the trainable parameter count, (PFNN) the ``PFNNSpec``, the model files read ({"kinematic": path,
    "pae": path or None}) and what its impulse inputs are fed (``impulse_source``)."""

    kind: str
    models: object
    meta: dict
    n_params: int
    pfnn: PFNNSpec | None = None
    files: dict | None = None
    impulses_fed: str = "simulator"

    @property
    def pfnn_phase(self) -> str | None:
        return None if self.pfnn is None else self.pfnn.mode


def _simulate_stage(ds) -> dict:
    return ds.manifest.get("stages", {}).get("simulate", {}).get("config", {})


def dataset_character(ds):
    """The dataset's simulated character: bone lengths and standing pose of its reference clip (frame 0 of
    the walk ``pomp simulate`` uses; ``sim.dataset_sim.choose_reference_clip``)."""
    ref = ds.clip(choose_reference_clip(ds, _simulate_stage(ds).get("reference_clip")),
                  ["local_rotations", "local_translations"])
    sk = ds.skeleton().replace(offsets=np.asarray(ref["local_translations"][0], np.float64))
    return build_character(sk, ref_rotations=np.asarray(ref["local_rotations"][0], np.float64))


def dataset_ground_offset(ds) -> float:
    """Depth (m) of the simulator floor below the dataset's ground that ``pomp simulate`` replayed ``ds``
    with (``sim.dataset_sim.stage_ground_offset`` of its simulate stage; 0 without one)."""
    return stage_ground_offset(ds.manifest.get("stages", {}).get("simulate"))


def dataset_sim(ds, terrain=None, substeps: int | None = None, root_bound: float | None = None):
    """A ``sim.step.Sim`` for the dataset's character (``dataset_character``) on ``terrain`` (None: flat
    plane), at the dataset's fps, with the simulate stage's substeps, the closed loop's residual root bound
    (``dataset_sim.closed_loop_root_bound``: the stage's when the PD replayed the data) and its floor
    ``dataset_ground_offset`` below the dataset's ground: the simulator the training data came from.
    substeps / root_bound override the stage's."""
    stage = _simulate_stage(ds)
    substeps = int(stage.get("substeps", SimulateConfig.substeps)) if substeps is None else int(substeps)
    root_bound = closed_loop_root_bound(stage) if root_bound is None else root_bound
    ch = dataset_character(ds)
    pd = root_bounded_pd(PDConfig(), character_mass(build_model(ch)), ch.height, root_bound)
    return make_sim(ch, terrain, SimConfig(fps=float(ds.fps), substeps=substeps, pd=pd,
                                           ground_offset=dataset_ground_offset(ds)))


def make_terrain_for(cfg: EvalConfig):
    """``sim.terrain.make_terrain`` of cfg.terrain (None for "flat")."""
    if cfg.terrain == "flat":
        return None
    return make_terrain(cfg.terrain_seed, TerrainConfig(kind=cfg.terrain))


def impulse_source(meta: dict, use_dynamics: bool, kinematic_impulses: str) -> str:
    """What a rollout feeds the impulse inputs of a checkpoint (``meta["pairs"]["impulses"]``: "dataset" = the
    replay's, "zeros"): "simulator" (the loop's contacts of the last step), "masked" (normalised to exactly 0:
    trained as zeros, or no simulator and ``kinematic_impulses`` "mask") or "zeros" (no simulator, zero
    impulses normalised as they come)."""
    trained = (meta.get("pairs") or {}).get("impulses", "zeros")
    if trained == "zeros":
        return "masked"
    if use_dynamics:
        return "simulator"
    return "masked" if kinematic_impulses == "mask" else "zeros"


def mask_impulse_inputs(models, layout):
    """``models`` with the impulse inputs normalised to exactly 0 (x_std = +inf)."""
    x_std = np.array(models.norm["x_std"], np.float32)
    x_std[layout.x_slices["impulses"]] = np.inf
    return replace(models, norm=dict(models.norm, x_std=jnp.asarray(x_std)))


def _with_window_mode(models, mode: str | None):
    """``models`` with the phase module's inference window in ``mode`` (None or no window: unchanged)."""
    cfg = models.config
    if mode is None or cfg.window is None or cfg.window.mode == mode:
        return models
    return replace(models, config=replace(cfg, window=replace(cfg.window, mode=mode)))


def rollout_setting(gen: Generator, cfg: EvalConfig) -> dict:
    """The conditions a generator was rolled out under (every table and ``pomp eval`` JSON records it): the
    input conditioning (``loop.condition_inputs``: the checkpoint's statistics, untrained and static columns
    masked, the clip), what the impulse and phase inputs were trained on and are fed, the simulator, the
    loop's phase filter and window, the sampler seed."""
    lc = gen.models.config
    pairs = gen.meta.get("pairs") or {}
    if gen.kind in MODELS_WITH_LOOP:
        phase_fed = "phase module" if lc.use_phase_module else "predicted phase"
    else:
        phase_fed = f"PFNN scalar phase ({gen.pfnn_phase})"
    return {"input_conditioning": "loop.condition_inputs", "input_clip": lc.input_clip,
            "masked_inputs": "untrained (phase / impulses trained as zeros), static (std at the floor, joints above "
                             "the root)",
            "impulses_trained": pairs.get("impulses"), "impulses_fed": gen.impulses_fed,
            "phase_trained": pairs.get("phase"), "phase_fed": phase_fed,
            "dynamics": bool(lc.use_dynamics), "physics": cfg.physics if lc.use_dynamics else None,
            "controller": cfg.controller if lc.use_dynamics else None,
            "phase_smoothing": lc.phase_smoothing if lc.use_phase_module else None,
            "window_mode": lc.window.mode if lc.use_phase_module and lc.window is not None else None,
            "anchor": lc.anchor if gen.kind in MODELS_WITH_LOOP else None, "sampler_seed": cfg.seed}


def load_generator(checkpoint_path, ds, cfg: EvalConfig = EvalConfig(), *, pae_path=None, sim=None,
                   terrain=None, foot_rest: np.ndarray | None = None) -> Generator:
    """Load a ``pomp train`` checkpoint (POMP, POMP-MoE or PFNN) for rolling out on dataset ``ds``.

    POMP / POMP-MoE: ``loop.load_models`` (with ``sim`` when cfg.use_dynamics, default ``dataset_sim``;
    ``pae_path`` default DATASET/models/pae_aligned.npz when cfg.use_phase_module and the file exists).
    PFNN: kinematic only; ``foot_rest`` (n_feet,) m: the feet's standing heights for its contact phase.
    Both under cfg's rollout setting: the input clip, the impulses of a rollout without a simulator
    (``impulse_source``), the loop's phase filter and window mode.
    """
    params, kcfg, meta = load_model(checkpoint_path)
    kind = meta["model"]
    sk = ds.skeleton()
    if meta["layout"].num_joints != sk.num_joints:
        raise PompInputError(f"checkpoint has {meta['layout'].num_joints} joints, dataset {ds.path} has "
                             f"{sk.num_joints}", path=checkpoint_path)
    if kind in MODELS_WITH_LOOP:
        if cfg.use_dynamics and sim is None:
            sim = dataset_sim(ds, terrain, cfg.substeps, root_bound=0.0 if cfg.controller == "mpc" else None)
        wants_pem = cfg.use_phase_module and runs_phase_module(cfg.use_dynamics, cfg.kinematic_phase)
        if pae_path is None and wants_pem:
            cand = default_model_path(ds.path, True)
            pae_path = cand if cand.exists() else None
        kw = {} if cfg.use_dynamics else {"skeleton": sk, "character": dataset_character(ds)}
        if cfg.phase_smoothing is not None:
            kw["phase_smoothing"] = float(cfg.phase_smoothing)
        use_pem = wants_pem and pae_path is not None
        models = load_models(checkpoint_path, pae_path, sim=sim if cfg.use_dynamics else None, terrain=terrain,
                             fps=float(ds.fps), use_dynamics=cfg.use_dynamics, use_phase_module=use_pem,
                             input_clip=cfg.input_clip, **kw)
        models = _with_window_mode(models, cfg.window_mode)
        fed = impulse_source(meta, cfg.use_dynamics, cfg.kinematic_impulses)
        if fed == "masked":
            models = mask_impulse_inputs(models, meta["layout"])
        files = {"kinematic": str(checkpoint_path), "pae": str(pae_path) if use_pem else None}
        return Generator(kind, models, meta, n_params(kind, params), files=files, impulses_fed=fed)
    models = make_models(params, kcfg, mask_untrained_inputs(meta), meta["layout"], fps=float(ds.fps), skeleton=sk,
                         terrain=terrain, use_dynamics=False, use_phase_module=False, root=root_joint(sk),
                         character=dataset_character(ds), input_clip=cfg.input_clip)
    fed = impulse_source(meta, False, cfg.kinematic_impulses)
    if fed == "masked":
        models = mask_impulse_inputs(models, meta["layout"])
    feet = foot_joints(sk)
    rest = np.zeros(len(feet)) if foot_rest is None else np.asarray(foot_rest, np.float64)
    spec = PFNNSpec(meta["pairs"].get("pfnn_phase", "contacts"), tuple(int(f) for f in feet),
                    tuple(bool(is_left(sk.names[f])) for f in feet), tuple(float(v) for v in rest))
    return Generator(kind, models, meta, n_params(kind, params), spec, files={"kinematic": str(checkpoint_path),
                                                                           "pae": None}, impulses_fed=fed)


__all__ = ["PFNNSpec", "Generator", "dataset_character", "dataset_ground_offset", "dataset_sim",
           "make_terrain_for", "impulse_source", "mask_impulse_inputs", "rollout_setting", "load_generator"]

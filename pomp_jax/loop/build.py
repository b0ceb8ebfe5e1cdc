"""Building ``LoopModels`` from parts or checkpoints: shape checks, static-input masking, rest pose, facing pairs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.kinematic.config import KINEMATIC_PHASES, KinematicConfig
from pomp_jax.kinematic.io import load_model as load_kinematic
from pomp_jax.loop.geometry import world_positions
from pomp_jax.loop.types import LoopConfig, LoopModels
from pomp_jax.motion.canonical import root_joint
from pomp_jax.motion.features import across_pairs, left_right_pairs
from pomp_jax.motion.layout import MotionLayout
from pomp_jax.motion.skeleton import ancestors, forward_kinematics
from pomp_jax.motion.types import Skeleton
from pomp_jax.phase.io import load_model as load_pae
from pomp_jax.phase.pae import PAEConfig
from pomp_jax.phase.window import InferenceWindowConfig
from pomp_jax.phase.window import STD_FLOOR as PAE_STD_FLOOR
from pomp_jax.sim.character import Character
from pomp_jax.sim.pose import Pose
from pomp_jax.sim.step import Sim
from pomp_jax.sim.terrain import Terrain


def rest_pose(skeleton: Skeleton, character=None) -> Pose:
    """Standing pose at the origin facing +Z: the character's reference pose, else the skeleton's rest
    pose (identity rotations) lifted so its lowest joint is at y = 0."""
    j = skeleton.num_joints
    if character is not None:
        return Pose(jnp.asarray(character.ref_root_pos, jnp.float32),
                    jnp.asarray(character.ref_rotations, jnp.float32))
    rot = np.tile(np.array([1.0, 0, 0, 0], np.float32), (j, 1))
    _, gp = forward_kinematics(skeleton, rot, np.asarray(skeleton.offsets, np.float32))
    gp = np.asarray(gp)
    root_pos = np.asarray(skeleton.offsets[0], np.float64) - np.array([0.0, gp[:, 1].min(), 0.0])
    return Pose(jnp.asarray(root_pos, jnp.float32), jnp.asarray(rot))


def default_pairs(skeleton: Skeleton, rest: Pose) -> tuple[tuple[int, int], ...]:
    """The facing pairs ``features.motion_features`` would choose, from the rest pose."""
    gp = np.asarray(world_positions(skeleton, rest, root_of(skeleton, None)))[None]
    pairs = across_pairs(skeleton, gp, left_right_pairs(list(skeleton.names)))
    return tuple((int(a), int(b)) for a, b in pairs)


def root_of(skeleton: Skeleton, character) -> int:
    if character is not None:
        return int(character.root)
    return 0


def mask_static_inputs(norm: dict, layout: MotionLayout, skeleton: Skeleton, root: int, std_floor: float) -> dict:
    """Inputs that carry nothing the loop can reproduce are normalised to exactly 0 (x_std = +inf):

    - columns whose training std sits at the floor (constant in the training data: terrain heights of a
      dataset on flat ground, colliders that never touched, the trajectory's centre sample, one-hot labels of
      a single class); the network cannot have learned to use them, but a loop value off the training
      constant would be divided by the floor (1e-2) and arrive 100x amplified;
    - positions and velocities of joints ABOVE the root joint (static parents such as Bandai's
      ``joint_Root``): the data pipeline leaves them where the capture put them (a point on the floor the
      character walks away from), the loop carries them along with the root (identity rotations), so their
      root-frame values mean different things in training and in the loop.
    """
    cols = [layout.x_slices[key].start + 3 * a + k for key in ("positions", "velocities")
            for a in ancestors(skeleton.parents, root) for k in range(3)]
    return dict(norm, x_std=static_to_inf(norm["x_std"], std_floor, cols))


def static_to_inf(std, std_floor: float, columns: list[int]) -> np.ndarray:
    """A float32 copy of ``std`` with +inf where it sits at ``std_floor`` and at ``columns``."""
    out = np.array(std, np.float32)
    out[out <= std_floor * (1.0 + 1e-4)] = np.inf
    out[np.asarray(columns, np.int64)] = np.inf
    return out


def mask_static_window(pae_stats: dict, skeleton: Skeleton, root: int,
                       std_floor: float = PAE_STD_FLOOR) -> dict:
    """The PAE's statistics with ``input_std`` (3J,): the std the inference window is normalised by, +inf
    (normalised to exactly 0, the training value) for the velocity columns the PAE never saw move:

    - columns whose training std sits at the floor (``phase.window.velocity_stats``' 1e-5);
    - the joints ABOVE the root joint (static parents such as Bandai's ``joint_Root``): static where the
      capture put them in the data, carried along with the root in the loop. Unmasked, such a joint's ~1.4 m/s
      arrived divided by the 1e-5 floor, ~10^5 standard deviations, and the phase of the simulated pose had
      about 40 % of the data's amplitude (docs/phase.md).

    ``std`` itself is kept for denormalising the PAE decoder's output (``future_targets``)."""
    cols = [3 * a + k for a in ancestors(skeleton.parents, root) for k in range(3)]
    return dict(pae_stats, input_std=static_to_inf(pae_stats["std"], std_floor, cols))


def make_models(kinematic_params: dict, kinematic_cfg: KinematicConfig, norm: dict, layout: MotionLayout, *,
                fps: float, skeleton: Skeleton | None = None, sim: Sim | None = None,
                pae_params: dict | None = None, pae_cfg: PAEConfig | None = None, pae_stats: dict | None = None,
                terrain: Terrain | None = None, use_dynamics: bool = True, use_phase_module: bool = True,
                window: InferenceWindowConfig | None = None, input_std_floor: float | None = 1e-2,
                character: Character | None = None, **config_fields) -> LoopModels:
    """Check that the parts agree and build ``LoopModels``.

    skeleton: metres; default the sim character's. sim: from ``sim.step.make_sim`` (required with
    ``use_dynamics``). norm: the kinematic checkpoint's normalisation. window: default
    ``InferenceWindowConfig(fps, pae_cfg.window_seconds, mode="fade")``. ``config_fields``: other
    ``LoopConfig`` fields (anchor, future_targets, blend, trajectory_spacing_s, root, pairs, kinematic_steps,
    faults, phase_blend).
    ``input_std_floor``: the checkpoint's std floor (``PairsConfig.std_floor``); see ``mask_static_inputs``
    (None: no masking). character: the ``sim.character.Character`` whose reference (standing) pose the
    characters start in when there is no sim (default: the skeleton's rest pose, which need not be a standing
    pose: Bandai's has the root on the floor); with a sim, the sim's character.
    """
    if sim is not None:
        character = sim.meta.character
    if skeleton is None:
        if character is None:
            raise PompInputError("give a skeleton or a sim", field="skeleton")
        skeleton = character.skeleton
    j = skeleton.num_joints
    if layout.num_joints != j:
        raise PompInputError(f"layout has {layout.num_joints} joints, the skeleton {j}", field="layout")
    if (kinematic_cfg.d_x, kinematic_cfg.d_y) != (layout.d_x, layout.d_y):
        raise PompInputError(f"kinematic config d_x, d_y = {kinematic_cfg.d_x}, {kinematic_cfg.d_y}; the layout "
                             f"needs {layout.d_x}, {layout.d_y}", field="kinematic_cfg")
    for k, n in (("x_mean", layout.d_x), ("x_std", layout.d_x), ("y_mean", layout.d_y), ("y_std", layout.d_y)):
        if k not in norm:
            raise PompInputError(f"normalisation has no {k!r}", field="norm")
        check_shape(f"norm[{k!r}]", np.asarray(norm[k]), (n,))
    if use_dynamics:
        if sim is None:
            raise PompInputError("use_dynamics=True needs a Sim (sim.step.make_sim)", field="sim")
        if abs(sim.meta.config.fps - fps) > 1e-6:
            raise PompInputError(f"sim runs at {sim.meta.config.fps} fps, the loop at {fps}", field="fps")
        if len(sim.meta.collider_geoms) != layout.num_colliders:
            raise PompInputError(f"character has {len(sim.meta.collider_geoms)} colliders, the layout "
                                 f"{layout.num_colliders}", field="layout")
        if sim.meta.character.skeleton.num_joints != j:
            raise PompInputError("sim character and skeleton disagree on the joint count", field="skeleton")
    if use_phase_module:
        if pae_params is None or pae_cfg is None or pae_stats is None:
            raise PompInputError("use_phase_module=True needs pae_params, pae_cfg and pae_stats", field="pae")
        if abs(pae_cfg.fps - fps) > 1e-6:
            raise PompInputError(f"PAE is for {pae_cfg.fps} fps, the loop runs at {fps}", field="fps")
        if (pae_cfg.latent_channels, pae_cfg.trajectory_samples) != (layout.phase_channels,
                                                                      layout.trajectory_samples):
            raise PompInputError("PAE channels / samples differ from the layout's phase_channels / "
                                 "trajectory_samples", field="pae_cfg")
        if int(pae_params["enc"]["conv1"]["w"].shape[1]) != 3 * j:
            raise PompInputError("PAE input channels are not 3 x joints", field="pae_params")
        for k in ("mean", "std"):
            check_shape(f"pae_stats[{k!r}]", np.asarray(pae_stats[k]), (3 * j,))
        if window is None:
            # "fade": the residual correction ramps out over the K artificial frames (docs/phase.md)
            window = InferenceWindowConfig(fps=fps, window_seconds=pae_cfg.window_seconds, mode="fade")
    if layout.trajectory_samples < 3:
        raise PompInputError("the loop needs at least 3 trajectory samples", field="layout")
    if character is not None and character.skeleton.num_joints != j:
        raise PompInputError("character and skeleton disagree on the joint count", field="character")
    rest = rest_pose(skeleton, character)
    root = config_fields.pop("root", root_of(skeleton, character))
    pairs = config_fields.pop("pairs", None)
    if pairs is None:
        pairs = default_pairs(skeleton, rest)
    if input_std_floor is not None:
        norm = mask_static_inputs(norm, layout, skeleton, int(root), input_std_floor)
    if pae_stats is not None:
        pae_stats = mask_static_window(pae_stats, skeleton, int(root))
    cfg = LoopConfig(layout=layout, kinematic=kinematic_cfg, fps=float(fps), root=int(root), pairs=tuple(pairs),
                     pae=pae_cfg, window=window, use_dynamics=use_dynamics, use_phase_module=use_phase_module,
                     **config_fields)
    f32 = lambda t: None if t is None else jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), t)  # noqa: E731
    return LoopModels(cfg, kinematic_params, f32(dict(norm)), skeleton, rest, pae_params,
                      f32(pae_stats), sim if use_dynamics else None, terrain)


def mask_untrained_inputs(meta: dict) -> dict:
    """A checkpoint's normalisation (``meta["normalisation"]``) with the inputs it was trained WITHOUT
    (``meta["pairs"]``: phase "zeros", impulses "zeros") masked: x_std = +inf there, so they normalise to exactly
    0, as in training, whatever a rollout computes for them."""
    norm, layout, pairs = dict(meta["normalisation"]), meta["layout"], meta.get("pairs", {})
    x_std = np.array(norm["x_std"], np.float32)
    for k, src in (("phase_in", pairs.get("phase")), ("impulses", pairs.get("impulses"))):
        if src == "zeros":
            x_std[layout.x_slices[k]] = np.inf
    norm["x_std"] = x_std
    return norm


def runs_phase_module(use_dynamics: bool, kinematic_phase: str = "predicted") -> bool:
    """Whether the phase encoding module runs: always with the dynamic module (it encodes the simulated pose,
    paper sec. 3.3); without it only when ``kinematic_phase`` is "module" (the PAE then encodes the kinematic
    module's own output). The default "predicted" feeds y's predicted phase back (PFNN too advances its own):
    with the module on its own output the kinematic-only rollouts of /tmp/d3's models froze in a crouch or lay
    down in 9-28 of 31 val clips, with the predicted phase in none (docs/kinematic.md)."""
    if kinematic_phase not in KINEMATIC_PHASES:
        raise PompInputError(f"kinematic_phase={kinematic_phase!r}; expected one of {KINEMATIC_PHASES}",
                             field="kinematic_phase")
    return bool(use_dynamics) or kinematic_phase == "module"


def load_models(kinematic_path, pae_path=None, *, sim: Sim | None = None, terrain: Terrain | None = None,
                **kw) -> LoopModels:
    """``make_models`` from a ``pomp train`` checkpoint and (optionally) a ``pomp train-pae`` model file.

    Without a sim, give ``skeleton`` (the dataset's, metres) and ``fps`` (or a PAE file); the root joint
    defaults to the one the data pipeline used (``canonical.root_joint``: Hips, not a static parent such as
    Bandai's ``joint_Root``). ``use_phase_module`` defaults to ``runs_phase_module(use_dynamics)`` when a PAE is
    given (off without the dynamic module). Inputs the checkpoint was trained WITHOUT (``meta["pairs"]``: phase "zeros",
    impulses "zeros") are masked: their x_std is set to +inf, so they normalise to exactly 0, as in training,
    whatever the loop computes for them.
    """
    params, kcfg, meta = load_kinematic(kinematic_path)
    if not isinstance(kcfg, KinematicConfig):
        raise PompInputError("the closed loop runs the POMP kinematic module, not PFNN "
                             "(pomp_jax.eval.rollouts has a kinematic PFNN rollout)", path=kinematic_path)
    pae = {}
    if pae_path is not None:
        p, c, s, _ = load_pae(pae_path)
        pae = dict(pae_params=p, pae_cfg=c, pae_stats=s)
        kw.setdefault("fps", c.fps)
        kw.setdefault("use_phase_module", runs_phase_module(kw.get("use_dynamics", True)))
    else:
        kw.setdefault("use_phase_module", False)
    if "fps" not in kw:
        if sim is None:
            raise PompInputError("give fps (no PAE model and no sim to read it from)", field="fps")
        kw["fps"] = sim.meta.config.fps
    if sim is None and "root" not in kw and kw.get("skeleton") is not None:
        kw["root"] = root_joint(kw["skeleton"])
    norm, layout = mask_untrained_inputs(meta), meta["layout"]
    kw.setdefault("input_std_floor", float(meta.get("pairs", {}).get("std_floor", 1e-2)))
    return make_models(params, kcfg, norm, layout, sim=sim, terrain=terrain, **pae, **kw)

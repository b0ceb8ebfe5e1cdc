"""Training pairs (x_i, y_i) of the kinematic module from a prepared dataset (paper section 3.2).

For every frame i >= 1 of a clip whose trajectory window is valid (``window_valid`` at i, and also at i + 1
with the optional "next" trajectory target), with the parts in ``MotionLayout`` order:

    x_i = {phase_input[i-1], root_velocity[i-1], positions[i-1], velocities[i-1], traj_positions[i],
           traj_directions[i], terrain_heights[i], impulses[i], one_hot(content), one_hot(style)}
    y_i = {phase_output[i], positions[i], velocities[i], rot6d[i], root_velocity[i],
           future trajectory: window samples k = 1 .. L/2 of frame i (``layout.y_traj_samples``)}

Sources of the parts, recorded in ``Pairs.meta`` (and so in every checkpoint):

- ``pose_source``: the x-side joint positions/velocities of frame i-1 are the SIMULATED ones
  (``sim_positions`` / ``sim_velocities``, written by ``pomp simulate``) when every clip has them, else the
  mocap ones (``positions`` / ``velocities``). y always holds the mocap (kinematic target) pose.
- ``impulses``: ``"dataset"`` when the clips hold ``impulses`` (F, N_b, 3), else ``"zeros"`` (N_b = the
  character's collider count, ``character_colliders``).
- perturbed episodes (``pomp simulate --perturb``, manifest ``origin: perturb``) join the plain clips of their
  split; ``PairsConfig.perturbed_share`` sets their share of the frames (``mix_perturbed``). A model trained
  with ``impulses="zeros"`` (for rollouts without a simulator) gets none of them unless a share is given: it
  cannot see the bump that starts an episode's fall, so it learns falls without a cause, and its rollouts lie
  down (measured on /tmp/d3's val split: docs/kinematic.md, "Kinematic-only rollouts").
- ``phase``: ``"pae"`` from ``phase_input`` / ``phase_output`` (``pomp phase``), or ``"zeros"`` with
  ``use_phase=False`` (ablations and smoke runs only; the gating input is then constant).
- ``trajectory_target``: ``"current"`` (default: samples k = 1 .. L/2 of frame i's own window, in the root
  frame of i; the layout's reading of the paper's t_{i+1}) or ``"next"`` (the same samples of frame i+1's
  window, in the root frame of i+1; kept for experiments).

Everything is vectorised per clip and written into preallocated float32 arrays (no per-frame Python loop,
no second full-size copy). Normalisation: per-dimension mean and std over the TRAINING pairs, std floored at
``std_floor`` (constant columns such as zero impulses or one-hot labels of a single class stay finite).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.features import foot_joints, is_left
from pomp_jax.motion.layout import MotionLayout, assemble
from pomp_jax.motion.rotations import TWO_PI
from pomp_jax.sim.colliders import character_spec

DEFAULT_COLLIDERS = 15
DEFAULT_PHASE_CHANNELS = 5

_BASE_KEYS = ["positions", "velocities", "rot6d", "root_velocity", "traj_positions", "traj_directions",
              "terrain_heights", "window_valid", "contacts"]


@dataclass(frozen=True)
class PairsConfig:
    """How pairs are built. pose_source: "auto" (sim when present), "sim" or "mocap". impulses: "auto" (the
    replay's contact impulses when present) or "zeros" (a model for rollouts without a simulator)."""

    use_phase: bool = True
    pose_source: str = "auto"
    trajectory_target: str = "current"
    std_floor: float = 1e-2
    pfnn_phase: str = "auto"          # "pae" (dominant PAE channel), "contacts", or "auto" (pae if phase)
    perturbed_share: float | None = None   # share of training frames from perturbed episodes (None: the default)
    impulses: str = "auto"

    def perturbed(self) -> float | None:
        """The share ``mix_perturbed`` uses: ``perturbed_share`` when given, else all the episodes (None) with
        impulse inputs and none (0) with ``impulses="zeros"`` (see the module doc)."""
        if self.perturbed_share is not None:
            return self.perturbed_share
        return 0.0 if self.impulses == "zeros" else None

    def __post_init__(self) -> None:
        if self.pose_source not in ("auto", "sim", "mocap"):
            raise PompInputError(f"pose_source={self.pose_source!r}; expected auto|sim|mocap", field="pose_source")
        if self.trajectory_target not in ("next", "current"):
            raise PompInputError(f"trajectory_target={self.trajectory_target!r}; expected next|current",
                                 field="trajectory_target")
        if self.impulses not in ("auto", "zeros"):
            raise PompInputError(f"impulses={self.impulses!r}; expected auto|zeros", field="impulses")
        if self.pfnn_phase not in ("auto", "pae", "contacts"):
            raise PompInputError(f"pfnn_phase={self.pfnn_phase!r}; expected auto|pae|contacts", field="pfnn_phase")
        if self.perturbed_share is not None and not 0.0 <= self.perturbed_share < 1.0:
            raise PompInputError(f"perturbed_share={self.perturbed_share}; expected 0 <= share < 1",
                                 field="perturbed_share")
        if not self.std_floor > 0:
            raise PompInputError(f"std_floor={self.std_floor}; expected > 0", field="std_floor")


@dataclass
class Pairs:
    """x (N, d_x), y (N, d_y) float32; clip_id (N,) index into ``clips``; frame (N,) = i; phase (N,) the
    PFNN scalar phase of frame i-1 in radians; meta: the sources of every part (see module doc)."""

    x: np.ndarray
    y: np.ndarray
    clip_id: np.ndarray
    frame: np.ndarray
    phase: np.ndarray
    layout: MotionLayout
    clips: list[str]
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """{"x", "y", "phase"} for ``pomp_jax.training.fit``."""
        return {"x": self.x, "y": self.y, "phase": self.phase}


# ------------------------------------------------------------------------------------------- sources
def _first_clip_files(ds) -> set[str]:
    names = ds.clip_names()
    if not names:
        raise DatasetError("dataset has no clips", path=ds.path)
    with np.load(ds.path / ds.manifest["clips"][names[0]]["file"], allow_pickle=False) as z:
        return set(z.files)


def resolve_sources(ds, cfg: PairsConfig) -> dict:
    """Which arrays feed the pairs: {"pose_source", "impulses", "phase", "trajectory_target"}.

    Raises DatasetError when phase slots are missing and ``cfg.use_phase`` (run ``pomp phase`` or pass
    --no-phase), or when simulated poses are asked for and absent.
    """
    has_sim = ds.has_arrays(["sim_positions", "sim_velocities"])
    if cfg.pose_source == "sim" and not has_sim:
        raise DatasetError("no sim_positions/sim_velocities in the clips; run `pomp simulate` first or use "
                           "pose_source='mocap'", path=ds.path)
    pose = "sim" if (cfg.pose_source == "sim" or (cfg.pose_source == "auto" and has_sim)) else "mocap"
    has_phase = ds.has_arrays(["phase_input", "phase_output"])
    if cfg.use_phase and not has_phase:
        raise DatasetError("no phase_input/phase_output in the clips; run `pomp phase DATASET` first, or pass "
                           "--no-phase (zeros; for ablations and smoke runs only)", path=ds.path,
                           field="phase_input")
    pfnn = cfg.pfnn_phase
    if pfnn == "auto":
        pfnn = "pae" if cfg.use_phase else "contacts"
    if pfnn == "pae" and not cfg.use_phase:
        raise PompInputError("pfnn_phase='pae' needs the phase slots (use_phase=True)", field="pfnn_phase")
    imp = "dataset" if cfg.impulses == "auto" and ds.has_arrays(["impulses"]) else "zeros"
    return {"pose_source": pose, "impulses": imp,
            "phase": "pae" if cfg.use_phase else "zeros", "trajectory_target": cfg.trajectory_target,
            "pfnn_phase": pfnn}


def layout_for(ds, cfg: PairsConfig = PairsConfig()) -> MotionLayout:
    """The MotionLayout of a dataset: joints from the skeleton, S from the features config, C from the
    phase slots (default 5 with --no-phase), N_b from ``impulses`` (default 15), vocab sizes from the manifest."""
    names = ds.clip_names()
    if not names:
        raise DatasetError("dataset has no clips", path=ds.path)
    files = _first_clip_files(ds)
    s = int(ds.manifest["prepare_config"].get("features", {}).get("trajectory_samples", 13))
    c = DEFAULT_PHASE_CHANNELS
    nb = character_colliders(ds)
    first = ds.clip(names[0], [k for k in ("phase_input", "impulses") if k in files])
    if cfg.use_phase and "phase_input" in first:
        d = first["phase_input"].shape[1]
        if d % (2 * s):
            raise DatasetError(f"phase_input has {d} columns, not a multiple of 2 x {s} samples",
                               path=ds.path, field="phase_input")
        c = d // (2 * s)
    if "impulses" in first:
        nb = int(first["impulses"].shape[1])
    return MotionLayout(num_joints=len(ds.manifest["skeleton"]["names"]), num_colliders=nb, phase_channels=c,
                        trajectory_samples=s, n_gait=len(ds.vocab.get("content", [])),
                        n_style=len(ds.vocab.get("style", [])))


# -------------------------------------------------------------------------------------- PFNN phase
def pfnn_phase_from_pae(phase_input: np.ndarray, layout: MotionLayout) -> np.ndarray:
    """Scalar phase (F,) radians in [0, 2 pi) from the PAE phase encoding (F, 2 C S) (layout (S, C, 2)).

    The DOMINANT channel is the one with the largest mean amplitude |pe| over the clip (one channel per clip,
    so the phase does not jump between channels); the phase is atan2(pe_y, pe_x) at the centre sample.
    """
    s, c = layout.trajectory_samples, layout.phase_channels
    pe = np.asarray(phase_input, np.float64).reshape(len(phase_input), s, c, 2)[:, s // 2]      # (F, C, 2)
    amp = np.linalg.norm(pe, axis=-1)
    k = int(np.argmax(amp.mean(axis=0))) if len(pe) else 0
    return np.mod(np.arctan2(pe[:, k, 1], pe[:, k, 0]), TWO_PI)


def pfnn_phase_from_contacts(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """PFNN's phase (F,) radians in [0, 2 pi) from foot contacts: 0 at each left-foot touch-down, pi at each
    right-foot touch-down, linear in between (a repeated touch-down of one foot spans a full cycle). Before
    the first and after the last event the nearest segment's rate is extended; a clip with fewer than two
    events gets phase 0.

    left, right: (F,) bool, any left / right foot joint in contact.
    """
    left, right = np.asarray(left, bool), np.asarray(right, bool)
    f = len(left)
    on = lambda c: np.flatnonzero(c & ~np.concatenate([[c[0]], c[:-1]]))    # rising edges (not frame 0)
    ev = sorted([(int(i), 0.0) for i in on(left)] + [(int(i), np.pi) for i in on(right)])
    frames, phases = [], []
    for i, target in ev:
        if frames and i == frames[-1]:
            continue
        if not phases:
            phases.append(target)
        else:
            step = np.mod(target - phases[-1], TWO_PI)
            phases.append(phases[-1] + (step if step > 1e-9 else TWO_PI))
        frames.append(i)
    if len(frames) < 2:
        return np.zeros(f)
    frames_a, phases_a = np.asarray(frames, float), np.asarray(phases)
    t = np.arange(f, dtype=float)
    out = np.interp(t, frames_a, phases_a)
    r0 = (phases_a[1] - phases_a[0]) / (frames_a[1] - frames_a[0])
    r1 = (phases_a[-1] - phases_a[-2]) / (frames_a[-1] - frames_a[-2])
    out = np.where(t < frames_a[0], phases_a[0] + (t - frames_a[0]) * r0, out)
    out = np.where(t > frames_a[-1], phases_a[-1] + (t - frames_a[-1]) * r1, out)
    return np.mod(out, TWO_PI)


def foot_sides(ds) -> tuple[np.ndarray, np.ndarray]:
    """Masks over the ``contacts`` columns (the skeleton's foot joints): (left, right)."""
    sk = ds.skeleton()
    feet = foot_joints(sk)
    left = np.array([is_left(sk.names[j]) for j in feet])
    return left, ~left


# ------------------------------------------------------------------------------------------- pairs
def valid_frames(window_valid: np.ndarray, trajectory_target: str = "current") -> np.ndarray:
    """Indices i >= 1 with a valid window at i (and at i + 1 for the "next" target)."""
    wv = np.asarray(window_valid, bool).copy()
    if trajectory_target == "next":
        wv[:-1] &= wv[1:]
        wv[-1:] = False
    wv[:1] = False
    return np.flatnonzero(wv)


def clip_pairs(clip: dict[str, np.ndarray], layout: MotionLayout, sources: dict,
               foot_masks: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Pairs of one clip (its arrays as ``PreparedDataset.clip`` returns them): {"x" (n, d_x), "y" (n, d_y),
    "frame" (n,), "phase" (n,)}; ``sources`` from ``resolve_sources``."""
    i = valid_frames(clip["window_valid"], sources["trajectory_target"])
    p = i - 1
    f = len(clip["window_valid"])
    n = len(i)
    if n == 0:
        return {"x": np.zeros((0, layout.d_x), np.float32), "y": np.zeros((0, layout.d_y), np.float32),
                "frame": np.zeros(0, np.int32), "phase": np.zeros(0, np.float32)}
    if sources["phase"] == "pae":
        ph_in, ph_out = clip["phase_input"][p], clip["phase_output"][i]
    else:
        ph_in = np.zeros((n, layout.x_sizes()["phase_in"]), np.float32)
        ph_out = np.zeros((n, layout.y_sizes()["phase_out"]), np.float32)
    pos_key, vel_key = (("sim_positions", "sim_velocities") if sources["pose_source"] == "sim"
                        else ("positions", "velocities"))
    imp = (clip["impulses"][i] if sources["impulses"] == "dataset"
           else np.zeros((n, layout.num_colliders, 3), np.float32))

    def one_hot(ids: np.ndarray, k: int) -> np.ndarray:
        out = np.zeros((n, k), np.float32)
        if k:
            ok = ids[i] >= 0
            out[np.flatnonzero(ok), ids[i][ok]] = 1.0
        return out

    content = clip.get("content", np.full(f, -1, np.int32))
    style = clip.get("style", np.full(f, -1, np.int32))
    x_parts = {"phase_in": ph_in, "root_vel": clip["root_velocity"][p], "positions": clip[pos_key][p],
               "velocities": clip[vel_key][p], "traj_pos": clip["traj_positions"][i],
               "traj_dir": clip["traj_directions"][i], "terrain": clip["terrain_heights"][i], "impulses": imp,
               "gait": one_hot(content, layout.n_gait), "style": one_hot(style, layout.n_style)}
    t = i + 1 if sources["trajectory_target"] == "next" else i
    fut = layout.y_traj_samples
    y_parts = {"phase_out": ph_out, "positions": clip["positions"][i], "velocities": clip["velocities"][i],
               "rot6d": clip["rot6d"][i], "root_vel": clip["root_velocity"][i],
               "traj_pos": clip["traj_positions"][t][:, fut], "traj_dir": clip["traj_directions"][t][:, fut]}
    if sources["pfnn_phase"] == "pae":
        phase = pfnn_phase_from_pae(clip["phase_input"], layout)[p]
    else:
        left, right = foot_masks if foot_masks is not None else (np.zeros(0, bool), np.zeros(0, bool))
        c = np.asarray(clip["contacts"], bool)
        phase = pfnn_phase_from_contacts(c[:, left].any(axis=1), c[:, right].any(axis=1))[p]
    return {"x": assemble(x_parts, layout.x_slices), "y": assemble(y_parts, layout.y_slices),
            "frame": i.astype(np.int32), "phase": phase.astype(np.float32)}


def _clip_keys(sources: dict) -> list[str]:
    keys = list(_BASE_KEYS) + ["content", "style"]
    if sources["phase"] == "pae":
        keys += ["phase_input", "phase_output"]
    if sources["pose_source"] == "sim":
        keys += ["sim_positions", "sim_velocities"]
    if sources["impulses"] == "dataset":
        keys += ["impulses"]
    return keys


def character_colliders(ds) -> int:
    """N_b of the dataset's simulated character (its family file's collider list), for datasets without
    impulses yet; ``DEFAULT_COLLIDERS`` when the skeleton cannot be mapped to a character."""
    try:
        return len(character_spec(ds.skeleton()).colliders)
    except (PompInputError, ValueError, KeyError, StopIteration):
        return DEFAULT_COLLIDERS


def mix_perturbed(ds, names: list[str], share: float | None) -> tuple[list[str], dict]:
    """The clips of a split with perturbed episodes (manifest ``origin: perturb``) mixed in at ``share`` of
    the frames (None: as many as the split holds; 0: none). Perturbed clips are taken evenly spread over their
    sorted names until their frames reach share / (1 - share) x the plain frames. Returns (names, counts)."""
    clips = ds.manifest["clips"]
    plain = [n for n in names if clips[n].get("origin") != "perturb"]
    pert = [n for n in names if clips[n].get("origin") == "perturb"]
    frames = lambda ns: int(sum(int(clips[n]["frames"]) for n in ns))  # noqa: E731
    if share is not None and pert:
        want = share / (1.0 - share) * frames(plain)
        if want <= 0:
            pert = []
        elif want < frames(pert):
            for m in range(1, len(pert) + 1):
                picked = select_clips(pert, m)
                if frames(picked) >= want:
                    break
            pert = picked
    fp, fq = frames(plain), frames(pert)
    return sorted(plain + pert), {"plain_clips": len(plain), "plain_frames": fp, "perturbed_clips": len(pert),
                                  "perturbed_frames": fq, "perturbed_share": fq / max(fp + fq, 1)}


def select_clips(names: list[str], max_clips: int | None) -> list[str]:
    """At most ``max_clips`` names, evenly spread over the sorted list (so every label group is sampled)."""
    if max_clips is None or max_clips >= len(names):
        return list(names)
    if max_clips < 1:
        raise PompInputError(f"max_clips={max_clips}; expected >= 1", field="max_clips")
    idx = np.unique(np.round(np.linspace(0, len(names) - 1, max_clips)).astype(int))
    return [names[k] for k in idx]


def build_pairs(ds, split: str, cfg: PairsConfig = PairsConfig(), *, layout: MotionLayout | None = None,
                max_clips: int | None = None, progress: bool = False) -> Pairs:
    """All (x_i, y_i) of a split (unnormalised). ``max_clips`` takes an evenly spread subset of clips."""
    sources = resolve_sources(ds, cfg)
    layout = layout_for(ds, cfg) if layout is None else layout
    names, mix = mix_perturbed(ds, ds.clip_names(split), cfg.perturbed())
    names = select_clips(names, max_clips)
    if not names:
        raise DatasetError(f"no clips in split {split!r}", path=ds.path)
    masks = foot_sides(ds) if sources["pfnn_phase"] == "contacts" else None
    cap = sum(int(ds.manifest["clips"][nm]["frames"]) for nm in names)
    x = np.empty((cap, layout.d_x), np.float32)
    y = np.empty((cap, layout.d_y), np.float32)
    cid = np.empty(cap, np.int32)
    frame = np.empty(cap, np.int32)
    phase = np.empty(cap, np.float32)
    keys = _clip_keys(sources)
    it = names
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(names, desc=f"pairs {split}", unit="clip", dynamic_ncols=True)
    n = 0
    for k, nm in enumerate(it):
        part = clip_pairs(ds.clip(nm, keys), layout, sources, masks)
        m = len(part["frame"])
        x[n:n + m], y[n:n + m] = part["x"], part["y"]
        frame[n:n + m], phase[n:n + m] = part["frame"], part["phase"]
        cid[n:n + m] = k
        n += m
    if n == 0:
        raise DatasetError(f"split {split!r} has no frame with a valid trajectory window", path=ds.path)
    meta = dict(sources, split=split, clips=len(names), pairs=n, std_floor=cfg.std_floor,
                layout=asdict(layout), mix=mix)
    return Pairs(x[:n], y[:n], cid[:n], frame[:n], phase[:n], layout, names, meta)


# ---------------------------------------------------------------------------------- normalisation
def normalisation(x: np.ndarray, y: np.ndarray, std_floor: float = 1e-2, chunk: int = 65536
                  ) -> dict[str, np.ndarray]:
    """{"x_mean", "x_std", "y_mean", "y_std"} (float32) per dimension, std floored; float64 accumulation in
    chunks (no full-size temporary)."""
    def stats(a: np.ndarray):
        n = len(a)
        if n == 0:
            raise PompInputError("no samples to normalise", field="x")
        s1 = np.zeros(a.shape[1]); s2 = np.zeros(a.shape[1])
        for k in range(0, n, chunk):
            b = a[k:k + chunk].astype(np.float64)
            s1 += b.sum(0)
        mean = s1 / n
        for k in range(0, n, chunk):
            b = a[k:k + chunk].astype(np.float64) - mean
            s2 += (b * b).sum(0)
        std = np.sqrt(s2 / n)
        return mean.astype(np.float32), np.maximum(std, std_floor).astype(np.float32)

    xm, xs = stats(x)
    ym, ys = stats(y)
    return {"x_mean": xm, "x_std": xs, "y_mean": ym, "y_std": ys}


def normalise(a: np.ndarray, mean: np.ndarray, std: np.ndarray, *, inplace: bool = False) -> np.ndarray:
    """(a - mean) / std; ``inplace`` reuses ``a``'s memory (float32 arrays)."""
    if inplace:
        a -= mean
        a /= std
        return a
    return ((a - mean) / std).astype(np.float32)


def denormalise(a, mean, std):
    """Inverse of ``normalise`` (numpy or jax arrays)."""
    return a * std + mean


def norm_to_meta(norm: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """JSON-exact form of the normalisation (float32 values survive the float64 round trip)."""
    return {k: [float(v) for v in np.asarray(a, np.float32)] for k, a in norm.items()}


def norm_from_meta(meta: dict) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, np.float32) for k, v in meta.items()}

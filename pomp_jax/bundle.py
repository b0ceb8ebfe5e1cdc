"""Model folders: everything ``pomp demo --model PATH`` needs to run the closed loop, in one folder.

Layout (``model.json`` names the files; the names below are the defaults)::

    MODEL/model.json        {"format": "pomp-model", "version": 1, "kinematic": "kinematic.npz",
                             "pae": "pae_aligned.npz" | null, "skeleton": "skeleton.bvh",
                             "sim": {"substeps": 4, "root_bound": 1.0, "ground_offset": 0.05},
                             "vocab": {"content": [...],
                             "style": [...]}, "source": {...}}
    MODEL/kinematic.npz     a `pomp train` checkpoint (POMP kinematic module, normalisation, layout)
    MODEL/pae_aligned.npz   a `pomp train-pae --align` model (aligned-PAE); absent: no phase module
    MODEL/skeleton.bvh      the dataset's skeleton in metres (canonical: Y up, +Z forward), ONE frame: the
                            reference (standing) pose the simulated character was built from

``pack_model(dataset, out)`` makes one from a ``pomp pipeline`` output (DATASET/models/pomp-<config>.npz,
DATASET/models/pae_aligned.npz, the dataset's skeleton, the reference clip and substeps / root bound of its
``simulate`` stage), so the character and PD of the demo are the ones the training data was simulated
with. ``load_bundle(path)`` reads a folder back (``Bundle``); ``Bundle.models(terrain)`` builds
``loop.LoopModels`` (C MuJoCo model, MJX model, PD gains with the residual root bound).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax
import numpy as np

from pomp_jax import checkpoint
from pomp_jax import loop as L
from pomp_jax.errors import PompInputError
from pomp_jax.model_card import model_source
from pomp_jax.kinematic import data as kdata
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.kinematic.model import kinematic_init
from pomp_jax.motion import rotations as R
from pomp_jax.motion.bvh import read_bvh, write_bvh
from pomp_jax.motion.dataset import PreparedDataset
from pomp_jax.motion.layout import MotionLayout
from pomp_jax.motion.types import Clip, Skeleton
from pomp_jax.outputs import world_positions
from pomp_jax.phase.io import save_model
from pomp_jax.phase.pae import PAEConfig, pae_init
from pomp_jax.sim.character import build_character, character_mass
from pomp_jax.sim.colliders import character_spec
from pomp_jax.sim.dataset_sim import choose_reference_clip, closed_loop_root_bound, stage_ground_offset
from pomp_jax.sim.pd import PDConfig, root_bounded_pd
from pomp_jax.sim.scene import build_model
from pomp_jax.sim.step import SimConfig, make_sim

FORMAT = "pomp-model"
VERSION = 1
DEFAULTS = {"kinematic": "kinematic.npz", "pae": "pae_aligned.npz", "skeleton": "skeleton.bvh"}


@dataclass(frozen=True)
class Bundle:
    """A read model folder: file paths, skeleton (metres), reference rotations (J, 4), simulator settings,
    label vocabularies and the record of where it came from."""

    path: Path
    kinematic: Path
    pae: Path | None
    skeleton: Skeleton
    ref_rotations: np.ndarray
    substeps: int = 4
    root_bound: float = 1.0
    ground_offset: float = 0.0
    vocab: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)
    pd: PDConfig = field(default_factory=PDConfig)     # the character's PD gains (root rows from root_bound)

    def label_index(self, kind: str, word: str) -> int | None:
        """Index of the first label of vocabulary ``kind`` ("content" / "style") containing ``word``."""
        for i, name in enumerate(self.vocab.get(kind, [])):
            if word.lower() in str(name).lower():
                return i
        return None

    def character(self):
        return build_character(self.skeleton, ref_rotations=self.ref_rotations)

    def fps(self) -> float:
        """Frame rate of the models: the PAE's, else model.json's ``source.fps``."""

        if self.pae is not None:
            return float(checkpoint.load_meta(self.pae)["pae_config"]["fps"])
        fps = float(self.source.get("fps") or 0.0)
        if not fps > 0:
            raise PompInputError("cannot tell the frame rate: no PAE model and no fps in model.json's source",
                                 path=self.path / "model.json", field="source.fps")
        return fps

    def models(self, terrain=None, *, use_dynamics: bool = True, **loop_fields):
        """``loop.LoopModels`` of this folder on ``terrain`` (``sim.terrain.Terrain`` or None: flat), through
        ``loop.load_models`` (which masks inputs the checkpoint was trained without)."""

        fps = self.fps()
        sim = self.sim(fps, terrain) if use_dynamics else None
        kw = dict(loop_fields, fps=fps, use_dynamics=use_dynamics)
        if sim is None:       # kinematic only: start in the character's standing reference pose all the same
            kw["skeleton"] = self.skeleton
            kw.setdefault("character", self.character())
        return L.load_models(self.kinematic, self.pae, sim=sim, terrain=terrain, **kw)

    def sim(self, fps: float, terrain=None):
        """The MJX simulator of this character at ``fps`` with ``substeps``, the residual root bound and the
        floor ``ground_offset`` m below the dataset's ground (``dataset_sim.stage_ground_offset``; 0 when model.json
        has none, as folders written before the field); the PD's gains are ``pd``'s."""

        ch = self.character()
        pd = root_bounded_pd(self.pd, character_mass(build_model(ch)), ch.height, self.root_bound)
        return make_sim(ch, terrain, SimConfig(fps=fps, substeps=self.substeps, pd=pd,
                                               ground_offset=self.ground_offset))


def load_bundle(path) -> Bundle:
    """Read a model folder (module doc); clear errors name the missing file or field."""

    path = Path(path)
    mj = path / "model.json"
    if not path.is_dir():
        raise PompInputError("model folder not found", path=path)
    spec: dict = {}
    if mj.exists():
        try:
            spec = json.loads(mj.read_text())
        except json.JSONDecodeError as e:
            raise PompInputError(f"not valid JSON ({e.msg})", path=mj, line=e.lineno) from None
        if spec.get("format") != FORMAT:
            raise PompInputError(f"format {spec.get('format')!r}, expected {FORMAT!r}", path=mj, field="format")
    names = {k: spec.get(k, v) for k, v in DEFAULTS.items()}
    kin = path / names["kinematic"]
    if not kin.exists():
        raise PompInputError(f"no kinematic checkpoint {names['kinematic']!r} in the model folder (a "
                             "`pomp train` output; see pomp_jax/bundle.py)", path=kin)
    pae = path / names["pae"] if names["pae"] else None
    if pae is not None and not pae.exists():
        if "pae" in spec:
            raise PompInputError("the aligned-PAE model named in model.json is missing", path=pae, field="pae")
        pae = None
    sk_path = path / names["skeleton"]
    if not sk_path.exists():
        raise PompInputError("no skeleton BVH (the dataset's skeleton in metres, one reference frame)",
                             path=sk_path)
    clip = read_bvh(sk_path)
    sim = spec.get("sim", {})
    return Bundle(path=path, kinematic=kin, pae=pae, skeleton=clip.skeleton.replace(channels=None),
                  ref_rotations=np.asarray(clip.rotations[0], np.float64), substeps=int(sim.get("substeps", 4)),
                  root_bound=float(sim.get("root_bound", 1.0)),
                  ground_offset=_number(sim.get("ground_offset", 0.0), mj, "sim.ground_offset"), vocab=dict(spec.get("vocab", {})),
                  source=dict(spec.get("source", {})))


def _copy_inference_only(src, dst) -> None:
    """Copy a ``pomp train`` checkpoint without the optimiser state (only parameters ``0/...``, the
    re-estimated Gamma and the meta are read for inference): a third of the size."""

    with np.load(src, allow_pickle=False) as z:
        keep = {k: z[k] for k in z.files if k.startswith("0/") or k.startswith("inference/") or k == "__meta__"}
    if not any(k.startswith("0/") for k in keep):
        shutil.copyfile(src, dst)             # another layout: copy as is
        return
    checkpoint.atomic_write_npz(dst, keep)


def _number(value, path, field_name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PompInputError(f"{value!r} is not a number", path=path, field=field_name) from None
    if not np.isfinite(v):
        raise PompInputError(f"{value!r}; expected a finite number", path=path, field=field_name)
    return v


def write_bundle(out, kinematic, skeleton: Skeleton, ref_rotations: np.ndarray, *, pae=None, substeps: int = 4,
                 root_bound: float = 1.0, ground_offset: float = 0.0, vocab: dict | None = None, source: dict | None = None) -> Path:
    """Write a model folder: copy the checkpoint files, write skeleton.bvh (one frame) and model.json."""

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _copy_inference_only(kinematic, out / DEFAULTS["kinematic"])
    if pae is not None:
        shutil.copyfile(pae, out / DEFAULTS["pae"])
    j = skeleton.num_joints
    offs = np.asarray(skeleton.offsets, np.float64)
    clip = Clip(skeleton, np.asarray(ref_rotations, np.float64)[None], offs[None].copy(), 60.0, name="reference")
    write_bvh(out / DEFAULTS["skeleton"], clip,
              channels=[("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")]
              + [("Zrotation", "Yrotation", "Xrotation")] * (j - 1))
    spec = {"format": FORMAT, "version": VERSION, "kinematic": DEFAULTS["kinematic"],
            "pae": DEFAULTS["pae"] if pae is not None else None, "skeleton": DEFAULTS["skeleton"],
            "sim": {"substeps": int(substeps), "root_bound": float(root_bound),
                    "ground_offset": round(float(ground_offset), 5)}, "vocab": vocab or {},
            "source": source or {}}
    (out / "model.json").write_text(json.dumps(spec, indent=1) + "\n")
    return out


def pack_model(dataset, out, *, config: str = "small", kinematic=None, pae=None, note: str = "",
               extra_source: dict | None = None) -> Path:
    """Model folder from a ``pomp pipeline`` dataset (module doc; ``pomp pack``). kinematic / pae: other files than
    DATASET/models/pomp-<config>.npz and DATASET/models/pae_aligned.npz. model.json's ``source`` is written by
    ``model_card.model_source`` (the pipeline's command and code, the training run, the replay, the data's
    collections and licence); ``extra_source``: keys added on top (e.g. a licence the data does not tell)."""

    ds = PreparedDataset(dataset)
    kin = Path(kinematic) if kinematic else Path(dataset) / "models" / f"pomp-{config}.npz"
    if not kin.exists():
        raise PompInputError("kinematic checkpoint not found (run `pomp pipeline` or `pomp train`)", path=kin)
    pae_p = Path(pae) if pae else Path(dataset) / "models" / "pae_aligned.npz"
    sim_stage = ds.manifest.get("stages", {}).get("simulate", {})
    sim_cfg = sim_stage.get("config", {})
    ref_clip = choose_reference_clip(ds, sim_cfg.get("reference_clip"))
    ref = ds.clip(ref_clip, ["local_rotations"])["local_rotations"][0]
    source = {"clips": len(ds.clip_names()), "fps": ds.fps, "reference_clip": ref_clip, "note": note,
              **model_source(dataset, ds.manifest, kin, extra_source)}
    return write_bundle(out, kin, ds.skeleton(), ref, pae=pae_p if pae_p.exists() else None,
                        substeps=int(sim_cfg.get("substeps", 4)), root_bound=closed_loop_root_bound(sim_cfg),
                        ground_offset=stage_ground_offset(sim_stage), vocab=ds.vocab, source=source)


def random_kinematic_params(cfg, seed: int = 0) -> dict:
    """Random parameters with ``kinematic_init``'s structure, drawn in numpy (``kinematic_init`` itself takes
    ~20 s to compile on this CPU even for a tiny config): matrices uniform in +-1/sqrt(fan_in) (fan_in = the
    second-to-last axis), layer-norm scales 1, biases 0, the Gamma table 1 (``diffusion.initial_gamma``)."""


    shapes = jax.eval_shape(lambda k: kinematic_init(k, cfg), jax.random.PRNGKey(0))
    rng = np.random.default_rng(seed)

    def leaf(path, s):
        name = str(getattr(path[-1], "key", path[-1]))
        if name == "gamma" or name == "scale":
            return np.ones(s.shape, np.float32)
        if len(s.shape) < 2:
            return np.zeros(s.shape, np.float32)
        bound = 1.0 / np.sqrt(max(1, s.shape[-2]))
        return rng.uniform(-bound, bound, s.shape).astype(np.float32)

    return jax.tree_util.tree_map_with_path(leaf, shapes)


def write_random_bundle(out, skeleton: Skeleton, *, fps: float, preset: str = "small", seed: int = 0,
                        ref_rotations: np.ndarray | None = None, phase_channels: int = 5,
                        trajectory_samples: int = 13, pae_window_seconds: float = 2.0, n_gait: int = 0,
                        n_style: int = 0, substeps: int = 4, y_std: float = 0.05, kinematic_changes=None,
                        vocab: dict | None = None) -> Path:
    """An UNTRAINED model folder of the right structure (random weights) for tests and benchmarks: the
    layout of ``skeleton``'s character, a POMP kinematic module at ``preset`` sizes (plus
    ``kinematic_changes``), an aligned-PAE stand-in with ``PAEConfig.small``-style kernels. y is
    normalised around the standing reference pose (y_mean) with a small ``y_std``, so the random network's
    targets stay near standing. Its motion means nothing; its shapes and costs are a real model's."""



    j = skeleton.num_joints
    ref = np.tile([1.0, 0, 0, 0], (j, 1)) if ref_rotations is None else np.asarray(ref_rotations, np.float64)
    spec = character_spec(skeleton)                      # the colliders build_character makes, in its order
    root = skeleton.index(spec.root)
    lay = MotionLayout(num_joints=j, num_colliders=len(spec.colliders), phase_channels=phase_channels,
                       trajectory_samples=trajectory_samples, n_gait=n_gait, n_style=n_style)
    kcfg = KinematicConfig.from_layout(lay, preset, **dict(kinematic_changes or {}))
    gp = world_positions(skeleton, root, np.zeros((1, 3)), ref[None])[0]
    y_mean = np.zeros(lay.d_y, np.float32)
    y_mean[lay.y_slices["positions"]] = (gp - np.array([0.0, gp[:, 1].min(), 0.0])).ravel()
    rot = ref.copy()
    y_mean[lay.y_slices["rot6d"]] = np.asarray(R.quat_to_sixd(rot)).ravel()
    norm = {"x_mean": np.zeros(lay.d_x, np.float32), "x_std": np.ones(lay.d_x, np.float32),
            "y_mean": y_mean, "y_std": np.full(lay.d_y, y_std, np.float32)}
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    params = random_kinematic_params(kcfg, seed)
    meta = {"model": "pomp", "preset": preset, "model_config": json.loads(json.dumps(asdict(kcfg))),
            "layout": asdict(lay), "normalisation": kdata.norm_to_meta(norm), "untrained": True}
    kern = 2 * int(round(0.125 * fps)) + 1
    pcfg = PAEConfig(fps=fps, window_seconds=pae_window_seconds, latent_channels=phase_channels,
                     trajectory_samples=trajectory_samples, kernel_size=kern)
    stats = {"mean": np.zeros(3 * j, np.float32), "std": np.ones(3 * j, np.float32)}
    with tempfile.TemporaryDirectory() as tmp:
        kin, pae = Path(tmp) / "k.npz", Path(tmp) / "p.npz"
        checkpoint.save(kin, (params,), meta)
        save_model(pae, pae_init(k2, pcfg, 3 * j), pcfg, stats, {"untrained": True})
        return write_bundle(out, kin, skeleton, ref, pae=pae, substeps=substeps, vocab=vocab,
                            source={"fps": fps, "note": f"UNTRAINED random weights ({preset} sizes, seed {seed})"})


__all__ = ["write_random_bundle", "random_kinematic_params", "Bundle", "load_bundle", "write_bundle", "pack_model", "FORMAT", "DEFAULTS"]

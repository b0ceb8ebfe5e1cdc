"""The ``simulate`` dataset stage: replay every prepared clip (``replayer.ClipReplayer``) and store its sim slots.

Resumable: a clip is skipped when the manifest's ``stages.simulate.clips[name].hash`` equals this run's
config hash and its file holds every slot of ``SLOTS``. ``workers`` > 1 replays clips in that many spawned
processes (the parent alone writes files and the manifest). Each clip's record and the stage's carry the external
wrench on the root (``external_wrench``: ``wrench.external_wrench_summary``; the stage's over every physics
step of its clips, pooled from this run's values and the ``external_wrench`` slot of clips replayed before).
"""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.dataset import PrepareConfig, PreparedDataset
from pomp_jax.motion.features import FeatureConfig
from pomp_jax.motion.shards import Shard, fold_clips, remove_records, write_record
from pomp_jax.sim.replayer import ClipReplayer, ClipResult, SimulateConfig, config_hash
from pomp_jax.sim.terrain import Terrain
from pomp_jax.sim.terrain_fit import TerrainFit, terrain_library
from pomp_jax.sim.terrain_place import PlacedTerrain
from pomp_jax.sim.wrench import Wrench, pooled_summary, wrench_from_array

SLOTS = ("sim_positions", "sim_velocities", "impulses", "sim_failed")


def stage_ground_offset(stage: dict | None) -> float:
    """How far (m) the simulator's floor lay below the dataset's ground when a ``simulate`` stage replayed it
    (``pose.PoseMap.height_offset``, ``step.SimConfig.ground_offset``): the median over the stage's clips of
    ``-ground_m``, the shift that put each clip's foot colliders on the floor (flat-ground clips only when
    there are any; it varies by ~2 mm across Bandai-2's clips). 0.0 for a stage without clip records (no
    replay: the dataset's ground is the floor)."""
    clips = [c for c in (stage or {}).get("clips", {}).values() if isinstance(c, dict) and "ground_m" in c]
    flat = [c for c in clips if c.get("terrain", "flat") == "flat"]
    vals = [-float(c["ground_m"]) for c in (flat or clips)]
    return float(np.median(vals)) if vals else 0.0


CLOSED_LOOP_ROOT_BOUND = 1.0
"""Body weights: the residual root bound of the closed loop's PD (``pomp demo``, ``pomp eval --dynamics``) when the
dataset was replayed by the MPC. The closed loop has no controller that holds the character up without it yet
(issue 19, docs/physics.md), so its runs stay assisted and report the assist under ``external_wrench``."""


def closed_loop_root_bound(config: dict | None) -> float:
    """The residual root bound (body weights) a closed loop on a dataset's character runs its PD with, from the
    ``simulate`` stage's recorded ``config`` (``asdict(SimulateConfig)``; None: no replay): its own bound when the
    PD replayed the data (configs from before the controller field did), else ``CLOSED_LOOP_ROOT_BOUND`` (an
    MPC-replayed dataset: the PD is not what replayed it)."""
    cfg = config or {}
    if cfg.get("controller", "pd") == "pd":
        return float(cfg.get("root_bound", CLOSED_LOOP_ROOT_BOUND))
    return CLOSED_LOOP_ROOT_BOUND


def choose_reference_clip(ds, requested: str | None = None) -> str:
    """``requested``, else the first clip (sorted) labelled like a walk, else the first clip."""
    names = ds.clip_names()
    if not names:
        raise DatasetError("dataset has no clips", path=ds.path)
    if requested is not None:
        if requested not in names:
            raise PompInputError(f"reference clip {requested!r} is not in the dataset", field="reference_clip")
        return requested
    clips = ds.manifest["clips"]
    for n in names:
        if clips[n].get("labels", {}).get("content", "").lower().startswith("walk"):
            return n
    return names[0]


_WORKER: dict = {}


def clip_terrains(ds) -> tuple[dict[str, dict], list | None]:
    """(per-clip terrain records, the regenerated patch library or None). A clip's record is its manifest
    entry's ``terrain`` (``terrain_place.PlacedTerrain.record()``: a fitted patch of ``terrain_fit`` or a
    terrain laid by ``terrain_data``, one format); a dataset fitted before those entries existed has its
    records only under ``stages.terrain.clips`` (patch ids into the library). No record: flat ground."""
    records = {n: c["terrain"] for n, c in ds.manifest["clips"].items() if isinstance(c.get("terrain"), dict)}
    stage = ds.manifest.get("stages", {}).get("terrain")
    legacy = {n: r for n, r in (stage or {}).get("clips", {}).items() if n not in records and "config" not in r}
    if not legacy:
        return records, None
    library = terrain_library()
    stored = [list(r) for r in stage.get("library", [])]
    if stored != [[p.id, p.kind, p.seed] for p in library]:
        raise DatasetError("the terrain stage was fitted with a different patch library than this version "
                           "generates; refit it (pomp terrain DATASET --fit)",
                           path=ds.path / "manifest.json", field="stages.terrain.library")
    return {**legacy, **records}, library


def clip_placement(record: dict | None, library: list | None) -> PlacedTerrain | None:
    """A clip's terrain record as a ``PlacedTerrain`` (None: no record, or flat ground)."""
    if not record or record.get("kind") == "flat":
        return None
    if "config" in record:
        return PlacedTerrain.from_record(record)
    if library is None:
        return None
    fit = TerrainFit(int(record["patch"]), record["kind"], int(record["seed"]), float(record["yaw"]),
                     tuple(float(v) for v in record["offset"]), float(record.get("rms_mm", 0.0)) / 1000.0, 0.0)
    return fit.placement(library)


def clip_terrain(record: dict | None, library: list | None) -> Terrain | None:
    """The world heightfield of a clip's terrain record (None for flat ground or no record)."""
    p = clip_placement(record, library)
    return None if p is None else p.world()


def terrain_name(record: dict | None, library: list | None = None) -> str:
    """What a simulate record names as the clip's terrain: ``flat`` or ``PlacedTerrain.key()``."""
    p = clip_placement(record, library)
    return "flat" if p is None else p.key()


def _worker_init(path: str, cfg: SimulateConfig, ref_clip: str) -> None:
    ds = PreparedDataset(path)
    ref = ds.clip(ref_clip, ["local_rotations"])["local_rotations"][0]
    terrains, library = clip_terrains(ds)
    _WORKER.update(ds=ds, rep=ClipReplayer(ds.skeleton(), ds.fps, ref, cfg), pcfg=prepare_config(ds),
                   terrains=terrains, library=library)


def _worker_run(name: str) -> ClipResult:
    ds, rep = _WORKER["ds"], _WORKER["rep"]
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    terrain = clip_terrain(_WORKER["terrains"].get(name), _WORKER["library"])
    return rep.replay(name, a["local_rotations"], a["local_translations"], _WORKER["pcfg"], a["contacts"],
                      terrain=terrain)


def prepare_config(ds) -> PrepareConfig:
    """The ``PrepareConfig`` a prepared dataset was made with (its manifest's ``prepare_config``)."""
    pc = dict(ds.manifest["prepare_config"])
    feats = FeatureConfig(**pc.pop("features", {}))
    pc["split"] = tuple(pc.get("split", (0.8, 0.1)))
    return PrepareConfig(**{k: v for k, v in pc.items() if k in PrepareConfig.__dataclass_fields__}, features=feats)


def _has_slots(ds, name: str) -> bool:
    rec = ds.manifest["clips"][name]
    try:
        with np.load(ds.path / rec["file"], allow_pickle=False) as z:
            return set(SLOTS) <= set(z.files)
    except (OSError, ValueError):
        return False


def stored_wrench(ds, name: str) -> Wrench | None:
    """A clip's per-step external wrench from its ``external_wrench`` slot (frame 0, not stepped, dropped), or
    None when the clip was replayed by a version that did not store it."""
    try:
        with np.load(ds.path / ds.manifest["clips"][name]["file"], allow_pickle=False) as z:
            return wrench_from_array(z["external_wrench"][1:]) if "external_wrench" in z.files else None
    except (OSError, ValueError):
        return None


def stage_wrench(ds, names, values: dict) -> dict:
    """``external_wrench_summary`` over every physics step of the clips ``names``: their ``Wrench`` from
    ``values`` (name -> Wrench; filled here from the clip files for clips not in it, so each file is read once),
    plus ``clips`` (counted) and ``clips_without_values`` (replayed before the slot existed)."""
    got = []
    for n in names:
        if n not in values:
            values[n] = stored_wrench(ds, n)
        if values[n] is not None:
            got.append(values[n])
    return {**pooled_summary(got), "clips": len(got), "clips_without_values": len(names) - len(got)}


@dataclass
class SimulateSummary:
    written: int = 0
    skipped: int = 0
    failed_clips: list = field(default_factory=list)     # (name, error) of clips that raised
    results: list = field(default_factory=list)          # ClipResult of the clips written this run
    merged_shards: list = field(default_factory=list)    # shard records folded into the manifest


def simulate_dataset(path: str | Path, cfg: SimulateConfig = SimulateConfig(), *, clips: list[str] | None = None,
                     split: str | None = None, limit: int | None = None, workers: int = 1,
                     progress: bool = True, flush_every: int = 10, shard: Shard | None = None) -> SimulateSummary:
    """Replay the clips of a prepared dataset (all, a split, or ``clips``) and write their sim slots.

    ``shard``: replay only its share of those clips and record them in ``shards/simulate.K-of-N.json``, not the
    manifest (``motion/shards.py``); without it, the records of shards with this config hash are merged into the
    manifest's stage (the clips they left undone replayed here) and deleted."""
    ds = PreparedDataset(path)
    names = clips if clips is not None else ds.clip_names(split)
    # perturbed episodes (``perturb_replay``) are simulated motion already and carry their own slots
    names = [n for n in names if ds.manifest["clips"][n].get("origin") != "perturb"]
    if limit is not None:
        names = names[: int(limit)]
    if shard is not None:
        names = [n for n in names if shard.owns(n)]
    ref_clip = choose_reference_clip(ds, cfg.reference_clip)
    h = config_hash(replace(cfg, reference_clip=ref_clip), ds.fps)
    stage = dict(ds.manifest.get("stages", {}).get("simulate", {}))
    done = dict(stage.get("clips", {})) if stage.get("hash") in (None, h) else {}
    summary = SimulateSummary()
    summary.merged_shards = fold_clips(ds.path, "simulate", done, keep=lambda rec: rec.get("hash") == h)
    terrains, library = clip_terrains(ds)
    wrenches: dict = {}                       # clip name -> per-step external wrench (stage_wrench)

    def terrain_of(n: str) -> str:
        return terrain_name(terrains.get(n), library)

    todo = []
    for n in names:
        rec = done.get(n, {})
        if rec.get("hash") == h and rec.get("terrain", "flat") == terrain_of(n) and _has_slots(ds, n):
            summary.skipped += 1
        else:
            todo.append(n)

    def record() -> None:
        if shard is not None:
            write_record(ds.path, "simulate", shard, {"hash": h, "errors": dict(summary.failed_clips),
                                                      "clips": {n: r for n, r in done.items() if shard.owns(n)}})
            return
        ok = [r for r in done.values() if "mpjpe_mm" in r]
        frames = sum(r["frames"] for r in ok)
        info = {"hash": h, "config": json.loads(json.dumps(asdict(replace(cfg, reference_clip=ref_clip)),
                                                             default=str)),
                "fps": ds.fps, "gains": [list(g) for g in cfg.pd.gains],
                "character_mass_kg": float(np.mean([r["mass"] for r in ok])) if ok else None,
                "clips_done": len(ok), "frames": frames, "controller": cfg.controller,
                "seconds_per_frame": (float(sum(r.get("seconds", 0.0) for r in ok) / frames) if frames else None),
                "failed_frames": int(sum(r["failures"] for r in ok)),
                "clip_success_rate": float(np.mean([r["failures"] == 0 for r in ok])) if ok else None,
                "mpjpe_mm": float(sum(r["mpjpe_mm"] * r["frames"] for r in ok) / max(frames, 1)),
                "external_wrench": stage_wrench(ds, [n for n, r in done.items() if "mpjpe_mm" in r], wrenches),
                "errors": {n: e for n, e in summary.failed_clips}, "clips": done}
        ds.record_stage("simulate", info)

    def handle(res: ClipResult) -> None:
        ds.write_arrays(res.name, res.slots)
        done[res.name] = {"hash": h, "frames": res.frames, "mpjpe_mm": round(res.mpjpe_mm, 3),
                          "failures": res.failures, "retarget_rms_mm": round(res.retarget_rms_mm, 3),
                          "mass": round(res.mass, 3), "ground_m": round(res.ground, 4), "terrain": terrain_of(res.name),
                          "seconds": round(res.seconds, 2), "external_wrench": res.external_wrench}
        wrenches[res.name] = res.wrench
        res.slots = {}
        summary.results.append(res)
        summary.written += 1
        if summary.written % flush_every == 0:
            record()

    bar = None
    if progress:
        bar = tqdm(total=len(todo), desc="simulate", unit="clip")
    try:
        if workers <= 1 or len(todo) <= 1:
            _worker_init(str(ds.path), cfg, ref_clip)
            for n in todo:
                try:
                    handle(_worker_run(n))
                except (PompInputError, ValueError, FloatingPointError) as e:
                    summary.failed_clips.append((n, str(e)))
                if bar:
                    bar.update()
        else:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                     initargs=(str(ds.path), cfg, ref_clip)) as ex:
                futs = {n: ex.submit(_worker_run, n) for n in todo}
                for n, f in futs.items():
                    try:
                        handle(f.result())
                    except (PompInputError, ValueError, FloatingPointError) as e:
                        summary.failed_clips.append((n, str(e)))
                    if bar:
                        bar.update()
    finally:
        if bar:
            bar.close()
        if todo or (summary.merged_shards and shard is None):
            record()
    if shard is None:
        remove_records(ds.path, "simulate", summary.merged_shards)
    return summary



__all__ = ["SLOTS", "CLOSED_LOOP_ROOT_BOUND", "SimulateSummary", "simulate_dataset", "closed_loop_root_bound",
           "choose_reference_clip", "clip_terrains", "clip_terrain",
           "clip_placement", "terrain_name",
           "stage_ground_offset", "prepare_config", "stored_wrench", "stage_wrench"]

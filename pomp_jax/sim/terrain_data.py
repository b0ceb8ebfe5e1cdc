"""The terrain data stage (``pomp terrain DATASET --config CONFIG``): flat clips laid on procedural terrains.

For every flat clip of a prepared dataset (every split; not perturbed episodes, not clips fitted to a
non-flat patch, not variants) and each variant v < ``variants``: a terrain is laid under it
(``terrain_lay.lay_terrain``; kind and parameters drawn from ``(seed, crc32(clip name), v)``), the motion is
adapted to it (``motion.foot_ik.adapt_clip``: root height and leg IK, contacts kept), and the result is written
as a new clip ``NAME~KINDv`` with its source's labels and split: prepare's features of the adapted motion
(``dataset.clip_features``), the source's ``contacts``, ``terrain_heights`` from its own terrain
(``terrain_place.placed_features``), and the terrain record ``clips[NAME~KINDv].terrain`` that
``pomp simulate`` replays it on. A variant whose stance error exceeds ``tolerance_m`` (or whose swing foot
dips below the surface by more) is not written; it is listed under ``skipped`` with the reason, as is a clip
where no kind could be placed.

Manifest stage ``terrain_data``: config, hash, per variant (base, kind, seed, terrain, IK summary, seconds),
skipped. Resumable: a variant recorded with this config's hash (written, file present, or skipped) is not
redone; a dataset laid with another config is refused unless ``replace`` (its variants are then removed).
``stats.npz`` is rewritten at the end (``dataset.write_stats``) so the new training clips enter the
normalisation as prepare's do.
"""

from __future__ import annotations

import hashlib
import json
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pomp_jax.checkpoint import atomic_write_npz
from pomp_jax.errors import DatasetError
from pomp_jax.motion.dataset import PreparedDataset, clip_features, write_stats
from pomp_jax.motion.features import foot_joints
from pomp_jax.motion.foot_ik import adapt_clip, foot_groups
from pomp_jax.motion.skeleton import forward_kinematics
from pomp_jax.motion.types import Clip
from pomp_jax.sim.dataset_sim import prepare_config
from pomp_jax.sim.terrain import surface_heights
from pomp_jax.sim.terrain_lay import TerrainDataConfig, lay_terrain
from pomp_jax.sim.terrain_place import PlacedTerrain, placed_features

VERSION = 2          # 2: the variants' root frame stands on the surface under the root (ground_height)
STAGE = "terrain_data"


@dataclass
class TerrainDataSummary:
    written: int = 0
    skipped_done: int = 0                               # variants already done by an earlier run
    skipped: list = field(default_factory=list)         # (variant, reason) of variants not written
    removed: int = 0                                    # variants of another config removed (replace)
    seconds: float = 0.0
    stance_mm: list = field(default_factory=list)       # per written variant: max stance error (mm)


def config_hash(cfg: TerrainDataConfig) -> str:
    return hashlib.sha256(json.dumps({"version": VERSION, **cfg.record()}, sort_keys=True).encode()).hexdigest()[:16]


def flat_clips(ds: PreparedDataset) -> list[str]:
    """Clips a terrain may be laid under: not perturbed, not a variant, no non-flat terrain record."""
    out = []
    for n in ds.clip_names():
        rec = ds.manifest["clips"][n]
        if rec.get("origin") in ("perturb", "terrain"):
            continue
        if isinstance(rec.get("terrain"), dict) and rec["terrain"].get("kind") != "flat":
            continue
        out.append(n)
    return out


def _remove_variants(ds: PreparedDataset) -> int:
    clips = ds.manifest["clips"]
    gone = [n for n, r in clips.items() if r.get("origin") == "terrain"]
    for n in gone:
        (ds.path / clips.pop(n)["file"]).unlink(missing_ok=True)
    return len(gone)


def lay_variant(ds: PreparedDataset, name: str, v: int, cfg: TerrainDataConfig, seed: list[int]):
    """(variant name, arrays, terrain, IK summary) of variant ``v`` of clip ``name``, or (variant name or
    None, reason) when it cannot be laid or the IK misses the surface. The summary's ``not_placed`` lists the
    kinds tried first that could not be placed (and why)."""
    sk = ds.skeleton()
    feet = foot_joints(sk)
    rng = np.random.default_rng(seed)
    order = [cfg.kinds[int(i)] for i in rng.permutation(len(cfg.kinds))]
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts", "root_position", "root_yaw"])
    clip = Clip(sk, a["local_rotations"].astype(np.float64), a["local_translations"].astype(np.float64), ds.fps,
                name=name, labels=dict(ds.manifest["clips"][name].get("labels", {})))
    _, gp = forward_kinematics(sk, clip.rotations, clip.translations)
    groups = foot_groups(sk, feet)
    reasons = []
    placed = None
    for kind in order:
        got = lay_terrain(gp[:, feet][..., [0, 2]], a["contacts"], groups, a["root_position"][:, [0, 2]],
                          a["root_yaw"].astype(np.float64), kind, rng, cfg)
        if isinstance(got, PlacedTerrain):
            placed = got
            break
        reasons.append(got)
    if placed is None:
        return None, "; ".join(reasons)
    summ_extra = {"not_placed": reasons} if reasons else {}
    vname = f"{name}~{placed.kind}{v}"
    world = placed.world()

    def height_fn(xz):
        return surface_heights(world, xz)

    res = adapt_clip(clip, a["contacts"], feet, height_fn, cfg.foot_ik())
    summ = {**res.summary(), **summ_extra}
    worst = summ["stance_mm"]["max"]
    low = summ["swing_clearance_min_mm"]
    tol = cfg.tolerance_m * 1000.0
    if worst is None:
        return vname, "no stance frames"
    if worst > tol:
        return vname, (f"IK cannot reach the surface: stance foot error {worst:.1f} mm > tolerance {tol:.1f} mm "
                       f"({placed.kind})")
    if low is not None and low < -tol:
        return vname, f"swing foot {-low:.1f} mm below the surface (> tolerance {tol:.1f} mm; {placed.kind})"
    feats = clip_features(res.clip, prepare_config(ds), ground=height_fn)   # root frame on the surface
    feats["contacts"] = np.asarray(a["contacts"], np.float32)          # the source's timing, not re-detected
    feats["terrain_heights"] = placed_features(world, 0.0, np.zeros(2), feats["root_position"], feats["root_yaw"],
                                               feats["traj_positions"], feats["traj_directions"])
    return vname, feats, placed, summ


def lay_dataset_terrain(path: str | Path, cfg: TerrainDataConfig = TerrainDataConfig(), *,
                        clips: list[str] | None = None, limit: int | None = None, replace: bool = False,
                        progress: bool = True, flush_every: int = 10) -> TerrainDataSummary:
    """Run the stage on a prepared dataset (module doc). ``cfg`` is used as given (``terrain_lay.check_config``
    is the loader's check); ``clips`` / ``limit`` restrict the source clips."""
    t0 = time.perf_counter()
    ds = PreparedDataset(path)
    h = config_hash(cfg)
    summary = TerrainDataSummary()
    stage = dict(ds.manifest.get("stages", {}).get(STAGE, {}))
    if stage and stage.get("hash") != h:
        if not replace:
            raise DatasetError(f"terrain variants were laid with another config (hash {stage.get('hash')}, this "
                               f"one {h}); pass --replace to remove them and lay this one",
                               path=ds.path / "manifest.json", field=f"stages.{STAGE}.hash")
        summary.removed = _remove_variants(ds)
        stage = {}
    variants: dict = dict(stage.get("variants", {}))
    skipped: dict = dict(stage.get("skipped", {}))
    names = flat_clips(ds) if clips is None else list(clips)
    if limit is not None:
        names = names[: int(limit)]
    recs = ds.manifest["clips"]

    def record() -> None:
        ik = [r["ik"]["stance_mm"]["max"] for r in variants.values()]
        kinds: dict[str, int] = {}
        for r in variants.values():
            kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
        ds.record_stage(STAGE, {"hash": h, "version": VERSION, "config": cfg.record(), "written": len(variants),
                                "kinds": kinds, "skipped_count": len(skipped),
                                "stance_max_mm": {"mean": round(float(np.mean(ik)), 2) if ik else None,
                                                  "max": round(float(np.max(ik)), 2) if ik else None},
                                "variants": variants, "skipped": skipped})

    def done(name: str, v: int) -> bool:
        key = f"{name}#{v}"
        if key in skipped:
            return True
        vn = next((n for n, r in variants.items() if r["base"] == name and r["variant"] == v), None)
        return vn is not None and vn in recs and (ds.path / recs[vn]["file"]).exists()

    bar = tqdm(total=len(names) * cfg.variants, desc="terrain", unit="variant", disable=not progress)
    changed = summary.removed > 0
    try:
        for name in names:
            crc = zlib.crc32(name.encode())
            for v in range(cfg.variants):
                bar.update()
                if done(name, v):
                    summary.skipped_done += 1
                    continue
                ts = time.perf_counter()
                seed = [int(cfg.seed), int(crc), v]
                out = lay_variant(ds, name, v, cfg, seed)
                changed = True
                if len(out) == 2:
                    vname, reason = out
                    skipped[f"{name}#{v}"] = {"base": name, "variant": v, "seed": seed, "name": vname,
                                              "reason": reason}
                    summary.skipped.append((vname or f"{name}#{v}", reason))
                    continue
                vname, feats, placed, summ = out
                src = recs[name]
                file = f"clips/{vname}.npz"
                atomic_write_npz(ds.path / file, feats)
                recs[vname] = {"source": f"terrain:{name}", "sha256": src.get("sha256"),
                               "frames": int(src["frames"]), "fps": ds.fps, "labels": dict(src.get("labels", {})),
                               "split": src["split"], "file": file, "mirrored": bool(src.get("mirrored", False)),
                               "origin": "terrain", "base": name,
                               "terrain": {**placed.record(), "origin": "laid"}}
                variants[vname] = {"base": name, "variant": v, "seed": seed, "kind": placed.kind,
                                   "params": placed.record(), "ik": summ,
                                   "seconds": round(time.perf_counter() - ts, 2)}
                summary.written += 1
                summary.stance_mm.append(summ["stance_mm"]["max"])
                bar.set_postfix(written=summary.written, skipped=len(summary.skipped))
                if summary.written % flush_every == 0:
                    record()
    finally:
        bar.close()
        if changed or not stage:
            record()
    if changed:
        write_stats(ds.path, ds.manifest["clips"])
    summary.seconds = time.perf_counter() - t0
    return summary


__all__ = ["STAGE", "TerrainDataSummary", "config_hash", "flat_clips", "lay_dataset_terrain", "lay_variant"]

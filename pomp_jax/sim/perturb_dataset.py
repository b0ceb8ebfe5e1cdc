"""The perturbation dataset stage (``pomp simulate DATASET --perturb CONFIG``): every episode of
``perturb_replay.run_episode`` stored as an extra clip of the dataset (naming, arrays and resume rules in
``perturb_replay``'s module doc).

``--shard K/N`` (``motion/shards.py``): shard K runs the episodes whose clip name it owns and records their
clip and episode records in ``shards/perturb.K-of-N.json``; the command without ``--shard`` merges them (runs
what is missing) into the manifest.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pomp_jax.checkpoint import atomic_write_npz
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion.dataset import PreparedDataset, clip_features
from pomp_jax.motion.shards import Shard, fold_clips, remove_records, write_record
from pomp_jax.sim.contacts import impulses_in_root_frame
from pomp_jax.sim.dataset_sim import choose_reference_clip, clip_terrain, clip_terrains, prepare_config, stage_wrench
from pomp_jax.sim.perturb_replay import STATES, PerturbConfig, perturb_hash, run_episode
from pomp_jax.sim.replayer import ASSISTED_PD, ClipReplayer, SimulateConfig
from pomp_jax.sim.terrain import ground_fn
from pomp_jax.sim.wrench import wrench_array, wrench_from_array


@dataclass
class PerturbSummary:
    written: int = 0
    skipped: int = 0
    outcomes: dict = field(default_factory=dict)
    frames: dict = field(default_factory=dict)       # label -> frames
    errors: list = field(default_factory=list)
    merged_shards: list = field(default_factory=list)    # shard records folded into the manifest


def base_clips(ds, cfg: PerturbConfig) -> list[str]:
    """Names of the clips episodes start from: ``cfg.split``'s plain clips whose content starts with one of
    ``cfg.contents`` (all contents when empty)."""
    clips = ds.manifest["clips"]
    out = []
    for n in ds.clip_names(cfg.split):
        rec = clips[n]
        if rec.get("origin") == "perturb":
            continue
        c = rec.get("labels", {}).get("content", "")
        if not cfg.contents or any(c.startswith(p) for p in cfg.contents):
            out.append(n)
    return out


def getup_clips(ds) -> dict[str, str]:
    """face -> name of the dataset's get-up clip (content with 'getup' and 'faceup' / 'facedown')."""
    out: dict[str, str] = {}
    for n in ds.clip_names():
        rec = ds.manifest["clips"][n]
        c = (rec.get("labels", {}).get("content", "") + " " + n).lower().replace("_", "-")
        if "getup" in c.replace("-", "") and not rec.get("mirrored"):
            if "faceup" in c.replace("-", ""):
                out.setdefault("up", n)
            elif "facedown" in c.replace("-", ""):
                out.setdefault("down", n)
    return out


def getup_targets(ds, name: str, ref: np.ndarray, sim_cfg: SimulateConfig, terrain=None) -> np.ndarray:
    """Target qpos (G, nq) of a dataset get-up clip, retargeted and placed on the ground like any replay
    (ground from the feet's lowest points; frames that would sink are lifted)."""
    g = ds.clip(name, ["local_rotations", "local_translations"])
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, sim_cfg)
    return rep.targets(name, g["local_rotations"], g["local_translations"], None, terrain).target_qpos


def perturb_dataset(path: str | Path, cfg: PerturbConfig, sim_cfg: SimulateConfig = ASSISTED_PD, *,
                    progress: bool = True, shard: Shard | None = None) -> PerturbSummary:
    """Run ``cfg.episodes`` perturbed episodes (``shard``: its share of them) and store each as an extra clip
    (module doc). ``sim_cfg`` (default ``ASSISTED_PD``): the PD with its residual root bounds per phase
    (``PerturbConfig``), or ``controller`` "mpc": the sampling MPC with no assist in any phase (C MuJoCo only).
    Every episode's external wrench on the root is stored (clip slot and record ``external_wrench``) and pooled
    in the stage record."""
    if sim_cfg.controller == "mpc" and sim_cfg.engine != "c":
        raise PompInputError(f"the perturbed episodes run C MuJoCo; got engine {sim_cfg.engine!r}", field="engine")
    if sim_cfg.controller == "mpc" and sim_cfg.root_bound > 0:
        raise PompInputError(f"the MPC's perturbed episodes run at root bound 0; got {sim_cfg.root_bound} (an "
                             "assisted episode is the PD's: --controller pd --root-bound B)", field="root_bound")
    ds = PreparedDataset(path)
    bases = base_clips(ds, cfg)
    if not bases:
        raise DatasetError(f"no base clips with contents {list(cfg.contents)} in split {cfg.split!r}", path=ds.path)
    h = perturb_hash(cfg, sim_cfg, ds.fps)
    ref_clip = choose_reference_clip(ds, sim_cfg.reference_clip)
    ref = ds.clip(ref_clip, ["local_rotations"])["local_rotations"][0]
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, sim_cfg, cache={})     # keeps the last clip's retargeting
    pcfg = prepare_config(ds)
    terrains, library = clip_terrains(ds)
    getup_names = getup_clips(ds) if cfg.getup else {}
    getup_cache: dict = {}
    vocab = ds.manifest.setdefault("vocab", {})
    content_vocab = sorted(set(vocab.get("content", [])) | set(STATES))
    vocab["content"] = content_vocab
    clips = ds.manifest["clips"]
    summary = PerturbSummary()
    stage = dict(ds.manifest.get("stages", {}).get("perturb", {}))
    done = dict(stage.get("episodes", {})) if stage.get("hash") == h else {}

    def same(rec: dict) -> bool:
        return rec.get("hash") == h

    summary.merged_shards = fold_clips(ds.path, "perturb", done, same, key="episodes")
    fold_clips(ds.path, "perturb", clips, same)
    bar = None
    if progress:
        bar = tqdm(total=cfg.episodes, desc="perturb", unit="episode")

    wrenches: dict = {}                                  # episode -> Wrench (stage_wrench reads the rest)

    def record() -> None:
        outcomes: dict[str, int] = {}
        frames: dict[str, int] = {}
        for e in done.values():
            outcomes[e["outcome"]] = outcomes.get(e["outcome"], 0) + 1
            for k, v in e["frames_by_state"].items():
                frames[k] = frames.get(k, 0) + v
        summary.outcomes, summary.frames = outcomes, frames
        if shard is not None:
            own = {n: e for n, e in done.items() if shard.owns(n)}
            write_record(ds.path, "perturb", shard, {"hash": h, "episodes": own, "clips": {n: clips[n] for n in own if n in clips},
                                                     "errors": dict(summary.errors)})
            return
        ds.record_stage("perturb", {"hash": h, "config": json.loads(json.dumps(asdict(cfg), default=str)),
                                    "getup_clips": getup_names, "episodes_done": len(done), "outcomes": outcomes,
                                    "frames_by_state": frames, "errors": dict(summary.errors),
                                    "external_wrench": stage_wrench(ds, list(done), wrenches), "episodes": done})

    try:
        # episode k's draws depend on (seed, k) only; running them grouped by base clip retargets each clip once
        order = []
        for k in range(cfg.episodes):
            rng = np.random.default_rng([cfg.seed, k])
            order.append((bases[int(rng.integers(len(bases)))], k))
        for base, k in sorted(order):
            rng = np.random.default_rng([cfg.seed, k])
            rng.integers(len(bases))                      # the base-clip draw, as above
            name = f"perturb_{cfg.seed}_{k:04d}_{base}"
            if shard is not None and not shard.owns(name):
                continue
            if name in done and name in clips and (ds.path / clips[name]["file"]).exists():
                summary.skipped += 1
                if bar:
                    bar.update()
                continue
            t0 = time.perf_counter()
            try:
                a = ds.clip(base, ["local_rotations", "local_translations", "contacts"])
                terrain = clip_terrain(terrains.get(base), library)
                t = rep.targets(base, a["local_rotations"], a["local_translations"], a["contacts"], terrain)
                key = None if terrain is None else base
                if key not in getup_cache:
                    getup_cache.clear()
                    getup_cache[key] = {face: getup_targets(ds, gname, ref, sim_cfg, terrain)
                                        for face, gname in getup_names.items()}
                ep = run_episode(rep, t, cfg, rng, getup_cache[key])
            except (PompInputError, ValueError, FloatingPointError) as e:
                summary.errors.append((name, str(e)))
                if bar:
                    bar.update()
                continue
            sim_clip = rep.simulated_clip(t, ep.qpos, name)
            feats = clip_features(sim_clip, pcfg, ground=ground_fn(terrain))
            yaw = feats["root_yaw"].astype(np.float64)
            base_content = clips[base]["labels"].get("content")
            own = content_vocab.index(base_content) if base_content in content_vocab else -1
            content = np.where(ep.state >= 0, [content_vocab.index(STATES[max(s, 0)]) for s in ep.state], own)
            arrays = dict(feats)
            arrays.update({"sim_positions": feats["positions"], "sim_velocities": feats["velocities"],
                           "impulses": impulses_in_root_frame(ep.impulses, yaw).astype(np.float32),
                           "sim_failed": ep.failed, "state": ep.state, "content": content.astype(np.int32),
                           "external_wrench": np.concatenate([np.zeros((1, sim_cfg.substeps, 3), np.float32),
                                                              wrench_array(ep.wrench)])})
            file = f"clips/{name}.npz"
            atomic_write_npz(ds.path / file, arrays)
            by_state = {("own" if s < 0 else STATES[s]): int(np.sum(ep.state == s)) for s in (-1, 0, 1, 2)}
            clips[name] = {"source": f"perturb:{base}", "frames": int(len(ep.qpos)), "fps": ds.fps,
                           "labels": dict(clips[base]["labels"]), "split": clips[base]["split"], "file": file,
                           "mirrored": False, "origin": "perturb", "base": base, "seed": [cfg.seed, k]}
            done[name] = {**ep.record, "base": base, "frames": int(len(ep.qpos)), "frames_by_state": by_state,
                          "seconds": round(time.perf_counter() - t0, 2)}
            wrenches[name] = wrench_from_array(arrays["external_wrench"][1:])    # as stored (float32): a merge of
            # shards, which reads the slots, pools the same numbers
            summary.written += 1
            record()
            if bar:
                bar.update()
                bar.set_postfix(outcome=ep.outcome)
    finally:
        if bar:
            bar.close()
        record()
    if shard is None:
        remove_records(ds.path, "perturb", summary.merged_shards)
    return summary


__all__ = ["PerturbSummary", "base_clips", "getup_clips", "getup_targets", "perturb_dataset"]

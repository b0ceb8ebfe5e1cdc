"""A staged, resumable dataset folder: ``pomp prepare SRC OUT`` (its reader is ``motion/prepared.py``).

Layout of a prepared dataset ``OUT/``::
    manifest.json      format version, prepare config, skeleton, label vocabularies, one record per clip
                       (source, sha256, frames, labels, split, file), failures, and the stages run so far
    clips/NAME.npz     the clip's motion variables (see ``features.PREPARE_KEYS``), no pickle
    stats.npz          mean and std of every float feature over the training split

Every file is written atomically; the manifest is rewritten every few clips, so an interrupted run resumes
where it stopped (a clip whose source hash and output file are both present is skipped). A clip that fails
to parse is recorded under ``failures`` with its error and never stops the batch.

Sources are BVH files (folders, single files, tar archives) and DeepMimic motion files (folders or single
files, recognised by content: a JSON object with ``"Frames"``); ``prepare`` takes one source or several.
With ``onto`` (``pomp prepare --onto REFERENCE``) a clip whose skeleton differs from the reference's is
retargeted onto it (``motion/onto.py``) and its IK residual is recorded in its manifest record.

With ``shard`` (``--shard K/N``, ``motion/shards.py``) the run prepares only the clips shard K owns and records
them in ``shards/prepare.K-of-N.json`` (same layout as the manifest, plus ``skeleton_index``: the enumeration
index of the clip that gave the shard its skeleton, and ``complete``); a later run without ``shard`` folds every
shard record into the manifest (the skeleton of the lowest ``skeleton_index``; a record of another skeleton is
left for that run to redo), prepares what is missing, finalises and deletes the records.
"""

from __future__ import annotations

import hashlib
import math
import json
import os
import re
import tarfile
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import numpy as np
from tqdm.auto import tqdm

from pomp_jax.checkpoint import atomic_write_npz, atomic_write_text
from pomp_jax.errors import DatasetError, PompInputError
from pomp_jax.motion import onto as onto_mod
from pomp_jax.motion.bvh import parse_bvh
from pomp_jax.motion.canonical import canonicalize, mirror, resample, root_joint
from pomp_jax.motion.deepmimic import (find_deepmimic_character, is_deepmimic_motion, parse_deepmimic,
                                       read_deepmimic_character)
from pomp_jax.motion.features import FeatureConfig, GroundFn, foot_joints, left_right_pairs, motion_features
from pomp_jax.motion.limits import DEFAULT_LIMITS, InputLimits
from pomp_jax.motion.prepared import FORMAT_VERSION, PreparedDataset, describe, split_of
from pomp_jax.motion.shards import Shard, read_records, record_path, remove_records, write_record
from pomp_jax.motion.skeleton import fk_clip_full

__all__ = ["PrepareConfig", "PrepareSummary", "SourceItem", "PreparedDataset", "describe", "split_of", "prepare",
           "iter_sources", "source_digest", "load_canonical_clip", "clip_features", "labels_from_name",
           "deepmimic_labels_from_name", "read_label_map", "write_stats"]

BANDAI_NAME = re.compile(r"^(?:dataset-\d+_)?(?P<content>[A-Za-z-]+)_(?P<style>[A-Za-z-]+)_(?P<take>\d+)$")


@dataclass(frozen=True)
class PrepareConfig:
    """How raw clips become motion variables.

    target_fps: resampling rate (the paper works at 60 fps).
    scale: source length unit in metres (0.01 for centimetres); None detects it from the character height.
    fps_override: frame rate to use instead of the file's Frame Time (CMU Daz clips declare the wrong one).
    split: (train, validation) shares of clips; the rest is test. Assigned by a hash of the clip name.
    mirror: also write a left/right mirrored copy of every clip (suffix ``_mirror``; same split as its source).
    label_pattern: regular expression on the clip name whose named groups ``content`` and ``style`` give the
        labels (default: Bandai-Namco's ``{content}_{style}_{take}``); a user label map overrides it.
    """

    target_fps: float = 60.0
    scale: float | None = None
    fps_override: float | None = None
    split: tuple[float, float] = (0.8, 0.1)
    mirror: bool = False
    label_pattern: str = BANDAI_NAME.pattern
    features: FeatureConfig = field(default_factory=FeatureConfig)


def labels_from_name(name: str, pattern: str = BANDAI_NAME.pattern) -> dict[str, str]:
    """Labels from the named groups ``content``/``style`` of ``pattern`` (default: Bandai-Namco names,
    ``{content}_{style}_{take}``); names that do not match carry no labels."""
    m = re.match(pattern, name)
    if not m:
        return {}
    return {k: v for k, v in m.groupdict().items() if k in ("content", "style") and v}


def deepmimic_labels_from_name(name: str, character: str = "humanoid3d") -> dict[str, str]:
    """DeepMimic clip labels: content is the motion name without its character prefix, underscores turned
    into hyphens (``humanoid3d_getup_faceup`` -> ``getup-faceup``, ``humanoid3d_walk`` -> ``walk``); no style."""
    base = name[len(character) + 1:] if name.startswith(character + "_") else name
    content = base.replace("_", "-").strip("-")
    return {"content": content} if content else {}


def read_label_map(path: str | Path) -> dict[str, dict[str, str]]:
    """A user label map: JSON ``{clip name: {"content": ..., "style": ...}}``. Errors name the file and key."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PompInputError("label map not found", path=path) from None
    except json.JSONDecodeError as e:
        raise PompInputError(f"not valid JSON ({e.msg})", path=path, line=e.lineno) from None
    if not isinstance(data, dict):
        raise PompInputError("expected a JSON object {clip name: {label: value}}", path=path)
    out = {}
    for name, labels in data.items():
        if not isinstance(labels, dict) or not all(isinstance(v, str) for v in labels.values()):
            raise PompInputError("expected an object of string labels", path=path, field=name)
        unknown = set(labels) - {"content", "style"}
        if unknown:
            raise PompInputError(f"unknown label kinds {sorted(unknown)}; expected content, style",
                                 path=path, field=name)
        out[name] = dict(labels)
    return out


# ------------------------------------------------------------------------------------------------------
# Sources


@dataclass
class SourceItem:
    name: str          # clip name (file stem)
    origin: str        # human-readable location, e.g. "archive.tar.xz:./clip.bvh"
    data: bytes
    kind: str = "bvh"  # "bvh" or "deepmimic"
    character: str | None = None    # DeepMimic: the character file (None: not found, see ``tried``)
    tried: tuple[str, ...] = ()     # DeepMimic: character paths looked for when none was found


_MOTION_SUFFIXES = (".txt", ".json")


def _deepmimic_item(p: Path, data: bytes, character: str | Path | None, src: Path) -> SourceItem:
    if character is not None:
        return SourceItem(p.stem, str(p), data, "deepmimic", str(character))
    found, tried = find_deepmimic_character(p, roots=(src,) if src.is_dir() else ())
    return SourceItem(p.stem, str(p), data, "deepmimic", None if found is None else str(found),
                      tuple(str(t) for t in tried))


def iter_sources(src: str | Path, *, deepmimic_character: str | Path | None = None) -> Iterator[SourceItem]:
    """Yield the motion files of a folder (recursively, sorted), of a single file, or of a .tar/.tar.gz/.tar.xz
    archive (BVH members, in order). Motion files are ``.bvh`` files and DeepMimic motions (``.txt``/``.json``
    holding a JSON object with ``"Frames"``; other text files, such as DeepMimic character files or CMU's
    ``_gait.txt`` sidecars, are passed over). A DeepMimic motion's character is ``deepmimic_character`` or
    found by :func:`~pomp_jax.motion.deepmimic.find_deepmimic_character`."""
    src = Path(src)
    if not src.exists():
        raise PompInputError("source not found; expected a folder of .bvh or DeepMimic motion files, or a "
                             ".tar.xz of .bvh files", path=src)
    if deepmimic_character is not None and not Path(deepmimic_character).is_file():
        raise PompInputError("DeepMimic character file not found", path=deepmimic_character,
                             field="--deepmimic-character")
    if src.is_dir():
        found = False
        for p in sorted(p for p in src.rglob("*") if p.is_file() and p.suffix.lower() in (".bvh",) + _MOTION_SUFFIXES):
            data = p.read_bytes()
            if p.suffix.lower() == ".bvh":
                found = True
                yield SourceItem(p.stem, str(p), data)
            elif is_deepmimic_motion(data):
                found = True
                yield _deepmimic_item(p, data, deepmimic_character, src)
        if not found:
            raise PompInputError("no .bvh files and no DeepMimic motion files (JSON with \"Frames\") in this "
                                 "folder", path=src)
        return
    if not tarfile.is_tarfile(src):
        if src.suffix.lower() == ".bvh":
            yield SourceItem(src.stem, str(src), src.read_bytes())
            return
        data = src.read_bytes()
        if is_deepmimic_motion(data):
            yield _deepmimic_item(src, data, deepmimic_character, src)
            return
        raise PompInputError("not a folder, a .bvh file, a DeepMimic motion file (JSON with \"Frames\") or a "
                             "tar archive", path=src)
    found = False
    with tarfile.open(src, "r:*") as tar:
        for member in tar:
            if not member.isfile() or not member.name.lower().endswith(".bvh"):
                continue
            f = tar.extractfile(member)
            if f is None:
                continue
            found = True
            yield SourceItem(Path(member.name).stem, f"{src}:{member.name}", f.read())
    if not found:
        raise PompInputError("no .bvh members in this archive", path=src)


def source_digest(item: SourceItem) -> str:
    """sha256 of what a clip is made from: the file, and for DeepMimic also its character file."""
    h = hashlib.sha256(item.data)
    if item.kind == "deepmimic" and item.character is not None:
        h.update(Path(item.character).read_bytes())
    return h.hexdigest()


# ------------------------------------------------------------------------------------------------------
# One clip


@lru_cache(maxsize=8)
def _deepmimic_character(path: str, mtime: float):
    return read_deepmimic_character(path)


def load_canonical_clip(item: SourceItem, cfg: PrepareConfig, label_map: dict | None = None,
                        limits: InputLimits = DEFAULT_LIMITS):
    """Parse, canonicalise (metres, Y up, forward +Z, ground at y = 0) and resample one source clip.

    limits: largest input accepted, checked while parsing and on the resampled frame count.

    DeepMimic motions are read on their character (``item.character``), always in metres (``cfg.scale`` and
    ``cfg.fps_override`` are for BVH files), turned from their +X forward to +Z, and labelled by
    :func:`deepmimic_labels_from_name` unless ``cfg.label_pattern`` is not the default."""

    if item.kind == "deepmimic":
        if item.character is None:
            raise PompInputError("no DeepMimic character file found (looked for " + ", ".join(item.tried) +
                                 "); pass --deepmimic-character PATH", path=item.origin)
        char = _deepmimic_character(item.character, os.path.getmtime(item.character))
        clip = canonicalize(parse_deepmimic(item.data, char, source=item.origin, limits=limits), forward="+x",
                            scale=1.0)
        if cfg.label_pattern == BANDAI_NAME.pattern:
            labels = deepmimic_labels_from_name(item.name, Path(item.character).stem)
        else:
            labels = labels_from_name(item.name, cfg.label_pattern)
    else:
        try:
            text = item.data.decode("utf-8")
        except UnicodeDecodeError:
            text = item.data.decode("latin-1")
        clip = parse_bvh(text, source=item.origin, fps=cfg.fps_override, limits=limits)
        clip = canonicalize(clip, scale=cfg.scale)
        labels = labels_from_name(item.name, cfg.label_pattern)
    if abs(clip.fps - cfg.target_fps) > 1e-6:
        n = max(clip.num_frames - 1, 0) / clip.fps * cfg.target_fps
        limits.check_frames(math.floor(n + 1e-9) + 1 if math.isfinite(n) else math.inf, item.origin,
                            what=f"frames after resampling {clip.num_frames} frames at {clip.fps:g} fps to "
                                 f"{cfg.target_fps:g} fps")
        clip = resample(clip, cfg.target_fps)
    labels.update((label_map or {}).get(item.name, {}))
    return clip.replace(name=item.name, labels=labels)


def clip_features(clip, cfg: PrepareConfig, ground: GroundFn | None = None) -> dict[str, np.ndarray]:
    """Motion variables of a canonical clip (FK, skeleton roles, features) standing on ``ground`` (None:
    flat; ``features.motion_features``)."""
    sk = clip.skeleton
    grot, gpos = fk_clip_full(clip)
    return motion_features(clip, grot, gpos, root=root_joint(sk, clip.translations),
                           pairs=left_right_pairs(sk.names), feet=foot_joints(sk), cfg=cfg.features,
                           ground=ground)


# ------------------------------------------------------------------------------------------------------
# The prepare stage


def _config_record(cfg: PrepareConfig) -> dict:
    return json.loads(json.dumps(asdict(cfg)))


def _same_config(stored: dict, new: dict) -> bool:
    """Equal, where a setting missing from ``stored`` (added in a later version) counts as its default."""
    default = _config_record(PrepareConfig())
    return all(stored.get(k, default.get(k)) == v for k, v in new.items()) and set(stored) <= set(new)


def _skeleton_record(sk) -> dict:
    return {"names": list(sk.names), "parents": list(sk.parents),
            "offsets": np.asarray(sk.offsets, float).round(6).tolist()}


@dataclass
class PrepareSummary:
    written: int = 0
    skipped: int = 0
    failed: list[dict] = field(default_factory=list)
    frames: int = 0
    seconds: float = 0.0
    merged_shards: list[str] = field(default_factory=list)       # shard records folded in (file names)
    incomplete_shards: list[str] = field(default_factory=list)   # ... of shards that had not finished


def prepare(src: str | Path | list[str | Path] | tuple[str | Path, ...], out: str | Path,
            cfg: PrepareConfig = PrepareConfig(), *, progress: bool = True, limit: int | None = None,
            flush_every: int = 25, label_map: dict[str, dict[str, str]] | None = None,
            deepmimic_character: str | Path | None = None, onto=None, onto_map=None,
            onto_scale: float | str = "auto", limits: InputLimits = DEFAULT_LIMITS,
            shard: Shard | None = None) -> PrepareSummary:
    """Turn the clips of ``src`` (one source or several, in order) into a prepared dataset in ``out``
    (resumable; see module doc).

    label_map: {clip name: {"content": ..., "style": ...}} overriding labels parsed from clip names.
    deepmimic_character: character file for every DeepMimic motion (default: found beside the motions).
    onto: the training skeleton, an ``onto.OntoReference`` or a path for ``onto.load_reference`` (a BVH file,
        a prepared dataset folder, e.g. ``out`` itself once it holds clips); clips of another skeleton are
        retargeted onto it and record ``retarget`` (map, scale, IK residual in mm) in the manifest.
    onto_map: a skeleton map (``onto.SkeletonMap`` or JSON path) instead of the shipped ones.
    onto_scale: "auto" (stature ratio) or a number multiplying the source's positions.
    limits: largest input accepted; a clip beyond them is recorded as failed within seconds.
    shard: prepare only this shard's clips into its shard record (module doc); without it, shard records
        found in ``out`` are merged first.
    """
    sources = [src] if isinstance(src, (str, Path)) else list(src)
    if not sources:
        raise PompInputError("no source given; expected at least one folder, file or archive")
    out = Path(out)
    ref = smap = None
    if onto is not None:
        ref = onto if isinstance(onto, onto_mod.OntoReference) else onto_mod.load_reference(onto, scale=cfg.scale)
        if onto_map is not None:
            smap = onto_map if isinstance(onto_map, onto_mod.SkeletonMap) else onto_mod.read_skeleton_map(onto_map)
    elif onto_map is not None:
        raise PompInputError("a skeleton map needs a reference skeleton; pass --onto REFERENCE too",
                             field="--onto-map")
    (out / "clips").mkdir(parents=True, exist_ok=True)
    mpath = out / "manifest.json"
    main = _read_manifest(mpath, cfg)
    summary = PrepareSummary()
    earlier: dict = {}                                  # clips of manifest.json a shard need not redo
    if shard is None:
        manifest = main or _new_manifest(cfg)
        shard_paths, orphans = _fold_shards(out, manifest, cfg, summary)
    else:
        manifest = _read_manifest(record_path(out, "prepare", shard), cfg) or _new_shard_record(cfg, main)
        manifest["complete"] = False
        earlier = (main or {}).get("clips", {})
    clips: dict = manifest["clips"]
    failures: dict = manifest["failures"]
    t0 = time.perf_counter()
    bar = tqdm(desc="prepare", unit="clip", disable=not progress, dynamic_ncols=True)
    onto_opts = None if ref is None else (ref, smap, onto_scale)

    def flush() -> None:
        manifest["sources"] = sorted(set(manifest.get("sources", [])) | {str(s) for s in sources})
        if shard is None:
            atomic_write_text(mpath, json.dumps(manifest, indent=1))
        else:
            write_record(out, "prepare", shard, manifest)

    def items():
        for s in sources:
            yield from iter_sources(s, deepmimic_character=deepmimic_character)

    try:
        for n_seen, item in enumerate(items()):
            if limit is not None and n_seen >= limit:
                break
            if shard is not None and not shard.owns(item.name):
                continue
            try:
                digest = source_digest(item)
            except OSError as e:
                digest = hashlib.sha256(item.data).hexdigest()
                failures[item.name] = {"source": item.origin, "sha256": digest,
                                       "error": f"{item.character}: cannot read the character file ({e})"}
                summary.failed.append(failures[item.name])
                continue
            rec = clips.get(item.name) or earlier.get(item.name)
            if rec and rec["sha256"] == digest and (out / rec["file"]).exists():
                summary.skipped += 1
                bar.update(1)
                continue
            try:
                results = _prepare_one(item, cfg, manifest, label_map, onto_opts, limits)
            except (PompInputError, ValueError, KeyError) as e:  # a bad clip never stops the batch
                failures[item.name] = {"source": item.origin, "sha256": digest, "error": str(e)}
                summary.failed.append(failures[item.name])
                bar.update(1)
                continue
            if manifest.get("skeleton_index", 0) is None:      # a shard's first prepared clip
                manifest["skeleton_index"] = n_seen
            for name, feats, clip, extra in results:
                file = f"clips/{name}.npz"
                atomic_write_npz(out / file, feats)
                clips[name] = {"source": item.origin, "sha256": digest, "frames": int(clip.num_frames),
                               "fps": float(clip.fps), "labels": clip.labels, "split": split_of(name, cfg.split),
                               "file": file, "mirrored": name.endswith("_mirror"), **extra}
                summary.frames += int(clip.num_frames)
            failures.pop(item.name, None)
            summary.written += 1
            bar.update(1)
            bar.set_postfix(frames=summary.frames, failed=len(summary.failed))
            if summary.written % flush_every == 0:
                flush()
    finally:
        bar.close()
        flush()
    if shard is not None:
        manifest["complete"] = True
        flush()
        summary.seconds = time.perf_counter() - t0
        return summary
    if not clips:
        raise DatasetError("no clip could be prepared; see failures in the manifest", path=mpath)
    _finalise(out, manifest)
    flush()
    remove_records(out, "prepare", shard_paths)
    for file in set(orphans) - {c["file"] for c in manifest["clips"].values()}:
        (out / file).unlink(missing_ok=True)
    summary.seconds = time.perf_counter() - t0
    return summary


def _new_manifest(cfg: PrepareConfig) -> dict:
    return {"format_version": FORMAT_VERSION, "prepare_config": _config_record(cfg), "skeleton": None,
            "clips": {}, "failures": {}, "stages": {}}


def _new_shard_record(cfg: PrepareConfig, main: dict | None) -> dict:
    """An empty shard record: the dataset's skeleton when ``main`` (its manifest) has one (``skeleton_index``
    -1), else none until the shard's first clip prepares (``skeleton_index`` None until then)."""
    rec = _new_manifest(cfg)
    if main is not None and main.get("skeleton") is not None:
        rec["skeleton"], rec["skeleton_index"] = main["skeleton"], -1
    else:
        rec["skeleton_index"] = None
    return rec


def _read_manifest(path: Path, cfg: PrepareConfig) -> dict | None:
    """The manifest (or shard record) at ``path``, None if absent; refused when made with another config."""
    if not path.exists():
        return None
    manifest = json.loads(path.read_text())
    if not _same_config(manifest.get("prepare_config") or {}, _config_record(cfg)):
        raise DatasetError("this folder was prepared with another configuration "
                           f"({manifest.get('prepare_config')}); use a new output folder", path=path)
    return manifest


def _topology(sk: dict) -> tuple:
    return tuple(sk["names"]), tuple(sk["parents"])


def _fold_shards(out: Path, manifest: dict, cfg: PrepareConfig, summary: PrepareSummary
                 ) -> tuple[list[Path], list[str]]:
    """Fold the shard records of ``out`` into ``manifest`` (module doc); (their paths, clip files of records
    not folded)."""
    records = read_records(out, "prepare")
    for path, rec in records:
        if not _same_config(rec.get("prepare_config") or {}, _config_record(cfg)):
            raise DatasetError(f"shard record made with another configuration ({rec.get('prepare_config')})",
                               path=path)
    with_skeleton = [r for _, r in records if r.get("skeleton") is not None]
    if manifest["skeleton"] is None and with_skeleton:
        manifest["skeleton"] = min(with_skeleton, key=lambda r: r.get("skeleton_index") or 0)["skeleton"]
    orphans = []
    for path, rec in records:
        summary.merged_shards.append(path.name)
        if not rec.get("complete"):
            summary.incomplete_shards.append(path.name)
        if rec.get("skeleton") is not None and _topology(rec["skeleton"]) != _topology(manifest["skeleton"]):
            orphans += [c["file"] for c in rec.get("clips", {}).values()]
            continue
        manifest["clips"].update(rec.get("clips", {}))
        manifest["failures"].update(rec.get("failures", {}))      # retried by the run, as without shards
        manifest["sources"] = sorted(set(manifest.get("sources", [])) | set(rec.get("sources", [])))
    for name in manifest["clips"]:
        manifest["failures"].pop(name, None)
    return [p for p, _ in records], orphans


def _same_topology(a, b) -> bool:
    return (tuple(a.names), tuple(a.parents)) == (tuple(b.names), tuple(b.parents))


def _prepare_one(item: SourceItem, cfg: PrepareConfig, manifest: dict, label_map: dict | None, onto_opts=None,
                 limits: InputLimits = DEFAULT_LIMITS):
    clip = load_canonical_clip(item, cfg, label_map, limits)
    extra: dict = {}
    if onto_opts is not None and not _same_topology(clip.skeleton, onto_opts[0].skeleton):
        ref, smap, scale = onto_opts
        res = onto_mod.retarget_onto(clip, ref, smap, scale=scale)
        extra["retarget"] = {"onto": ref.source, "source_joints": clip.skeleton.num_joints, **res.summary()}
        clip = res.clip
    sk_rec = _skeleton_record(clip.skeleton)
    known = manifest["skeleton"]
    if known is not None and (known["names"], known["parents"]) != (sk_rec["names"], sk_rec["parents"]):
        raise DatasetError("skeleton differs from the dataset's (joint names or hierarchy); pass --onto REFERENCE "
                           "(e.g. this dataset's folder) to retarget it onto the dataset's skeleton, or prepare "
                           "clips of another skeleton into another folder", path=item.origin)
    out = [(item.name, clip_features(clip, cfg), clip, extra)]
    if cfg.mirror:
        m = mirror(clip).replace(name=item.name + "_mirror")
        out.append((m.name, clip_features(m, cfg), m, extra))
    if known is None:  # the dataset's skeleton is the first clip's that prepares
        manifest["skeleton"] = sk_rec
    return out


def write_stats(out: str | Path, clips: dict) -> dict[str, list]:
    """Write ``stats.npz``: mean and std of every float array over the training split's clips (``clips``: the
    manifest's records), per flattened frame. Returns {key: [frames, sum, sum of squares]}. Stages that add
    training clips call it again so their clips enter the normalisation the same way."""
    out = Path(out)
    sums: dict[str, list] = {}
    for name, rec in sorted(clips.items()):
        if rec["split"] != "train":
            continue
        with np.load(out / rec["file"], allow_pickle=False) as z:
            for k in z.files:
                a = z[k]
                if a.dtype.kind != "f":
                    continue
                a = a.astype(np.float64).reshape(a.shape[0], -1)
                s = sums.setdefault(k, [0, 0.0, 0.0])
                s[0] += a.shape[0]
                s[1] = s[1] + a.sum(0)
                s[2] = s[2] + (a * a).sum(0)
    stats = {}
    for k, (n, s1, s2) in sums.items():
        mean = s1 / n
        std = np.sqrt(np.maximum(s2 / n - mean**2, 0.0))
        stats[f"{k}/mean"] = mean.astype(np.float32)
        stats[f"{k}/std"] = std.astype(np.float32)
    if stats:
        atomic_write_npz(out / "stats.npz", stats)
    return sums


def _finalise(out: Path, manifest: dict) -> None:
    """Label vocabularies (sorted) and feature statistics over the training split."""
    clips = manifest["clips"] = dict(sorted(manifest["clips"].items()))     # the same order however made
    manifest["failures"] = dict(sorted(manifest["failures"].items()))
    manifest["vocab"] = {k: sorted({c["labels"][k] for c in clips.values() if k in c["labels"]})
                         for k in ("content", "style")}
    sums = write_stats(out, clips)
    manifest["stages"]["prepare"] = {"clips": len(clips), "frames": int(sum(c["frames"] for c in clips.values())),
                                     "train_frames": int(sums.get("positions", [0])[0]) if sums else 0,
                                     "retargeted": sum("retarget" in c for c in clips.values())}

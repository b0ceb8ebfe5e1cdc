"""Where a prepared dataset's motion came from and under which licence, for a model's ``model.json``.

Each mocap clip of the manifest (not the perturbed episodes or terrain variants, which inherit their base clip's
data) is matched, by its source path and name, against the motion collections this project knows
(``../shared/data/README.md``): Bandai-Namco-Research-Motiondataset (CC BY-NC 4.0), the CMU Graphics Lab Motion
Capture Database (free for any use), DeepMimic's motions (MIT) and this repository's procedural sample clips. A model inherits the most restrictive licence
of its data; clips of no known collection make the licence "unknown" until the user states it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class MotionCollection:
    name: str
    licence: str
    holder: str
    non_commercial: bool
    pattern: str             # regex searched (case-insensitive) in a clip's source path and its name


KNOWN = (
    MotionCollection("Bandai-Namco-Research-Motiondataset", "CC BY-NC 4.0", "(c) 2022 Bandai Namco Research Inc.",
                     True, r"bandai|(^|/)dataset-[12]_"),
    MotionCollection("DeepMimic motions", "MIT", "(c) 2018 Xue Bin Peng", False, r"deepmimic|humanoid3d_"),
    MotionCollection("CMU Graphics Lab Motion Capture Database", "free for any use", "Carnegie Mellon University",
                     False, r"(^|/)cmu"),
    MotionCollection("pomp-jax procedural sample clips (examples/sample-bvh)", "Apache-2.0", "the pomp-jax authors",
                     False, r"examples/sample-bvh"),
)


def collection_of(source: str, name: str) -> MotionCollection | None:
    """The known collection a clip comes from (its ``source`` path or ``name``), or None."""
    for c in KNOWN:
        if re.search(c.pattern, str(source), re.I) or re.search(c.pattern, str(name), re.I):
            return c
    return None


def dataset_licences(manifest: dict) -> dict:
    """{"data": [{"collection", "licence", "holder", "clips"}], "unknown_clips": [names (at most 5)],
    "unknown_count": n, "license": the model's licence in words} from a prepared dataset's manifest."""
    counts: dict[str, int] = {}
    unknown: list[str] = []
    for name, rec in manifest.get("clips", {}).items():
        if rec.get("origin") in ("perturb", "terrain"):
            continue
        c = collection_of(rec.get("source", ""), name)
        if c is None:
            unknown.append(name)
        else:
            counts[c.name] = counts.get(c.name, 0) + 1
    data = [{"collection": c.name, "licence": c.licence, "holder": c.holder, "clips": counts[c.name]}
            for c in KNOWN if c.name in counts]
    nc = [c for c in KNOWN if c.name in counts and c.non_commercial]
    if unknown:
        licence = (f"unknown: {len(unknown)} clip(s) of no known collection (e.g. {unknown[0]}); state the data's "
                   "licence (pomp pack --license ...)")
    elif nc:
        licence = f"{nc[0].licence} (non-commercial), inherited from the {nc[0].name} training data"
    else:
        licence = "the training data's: " + ", ".join(f"{d['licence']} ({d['collection']})" for d in data)
    return {"data": data, "unknown_clips": unknown[:5], "unknown_count": len(unknown), "license": licence}


__all__ = ["KNOWN", "MotionCollection", "collection_of", "dataset_licences"]

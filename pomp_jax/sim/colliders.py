"""Collider-to-joint mapping, kept as data in ``pomp_jax/assets/characters/*.json``.

One JSON file per skeleton family (``bandai22``, ``cmu31``) names the simulated root, which joints are
welded ("fixed") instead of ball joints, the PD gain group of each joint, and the colliders: shape, the
body (skeleton joint) it rides on and the joints it spans. ``fallback.json`` gives name-pattern rules for
unknown skeletons. Sizes are metres for a 1.70 m adult; ``character.py`` scales them by standing height.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.motion.types import Skeleton

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "characters"
SHAPES = ("capsule", "sphere", "box", "foot")


@dataclass(frozen=True)
class ColliderSpec:
    """One collider. ``frm``/``to`` are joint-name tuples whose centroid (reference pose) gives an end."""

    name: str
    body: str
    shape: str
    frm: tuple[str, ...]
    to: tuple[str, ...]
    radius: float = 0.05
    half: tuple[float, ...] = (0.1, 0.1)
    pad: float = 0.0
    toe: float = 0.05
    heel: float = 0.05
    segment: str = "whole"     # feet: "whole" heel..toe tip, "rear" heel..toe joint, "front" toe joint..toe tip


SEGMENTS = ("whole", "rear", "front")


@dataclass(frozen=True)
class CharacterSpec:
    family: str
    root: str
    lateral: tuple[str, str] | None
    kinds: dict[str, str] = field(default_factory=dict)      # joint -> "ball" | "fixed" (default ball)
    groups: dict[str, str] = field(default_factory=dict)     # joint -> PD gain group (default "default")
    colliders: tuple[ColliderSpec, ...] = ()


def family_names() -> list[str]:
    return sorted(p.stem for p in ASSETS.glob("*.json") if p.stem != "fallback")


def _load(name: str) -> dict:
    path = ASSETS / f"{name}.json"
    if not path.exists():
        raise PompInputError(f"unknown character family {name!r}; known: {family_names()}", path=path)
    return json.loads(path.read_text())


def _collider(d: dict, path: str) -> ColliderSpec:
    if d.get("shape") not in SHAPES:
        raise PompInputError(f"collider {d.get('name')!r}: shape {d.get('shape')!r}, expected one of {SHAPES}",
                             path=path, field="colliders")
    if d.get("segment", "whole") not in SEGMENTS:
        raise PompInputError(f"collider {d.get('name')!r}: segment {d.get('segment')!r}, expected one of {SEGMENTS}",
                             path=path, field="colliders")
    return ColliderSpec(name=d["name"], body=d["body"], shape=d["shape"], frm=tuple(d["from"]), to=tuple(d["to"]),
                        radius=float(d.get("radius", 0.05)), half=tuple(float(x) for x in d.get("half", (0.1, 0.1))),
                        pad=float(d.get("pad", 0.0)), toe=float(d.get("toe", 0.05)), heel=float(d.get("heel", 0.05)),
                        segment=str(d.get("segment", "whole")))


def detect_family(skeleton: Skeleton) -> str:
    """The first family whose ``match`` names are all in the skeleton, else ``"fallback"``."""
    names = set(skeleton.names)
    for fam in family_names():
        if set(_load(fam)["match"]) <= names:
            return fam
    return "fallback"


def character_spec(skeleton: Skeleton, family: str | None = None) -> CharacterSpec:
    """Collider/joint mapping for ``skeleton`` from its family file (detected when ``family`` is None)."""
    family = family or detect_family(skeleton)
    if family == "fallback":
        return _fallback_spec(skeleton)
    d = _load(family)
    path = str(ASSETS / f"{family}.json")
    missing = [n for n in d["match"] if n not in skeleton.names]
    if missing:
        raise PompInputError(f"skeleton lacks joints {missing} required by family {family!r}", path=path)
    cols = tuple(_collider(c, path) for c in d["colliders"])
    for c in cols:
        for n in (c.body, *c.frm, *c.to):
            if n not in skeleton.names:
                raise PompInputError(f"collider {c.name!r} names joint {n!r} not in the skeleton", path=path)
    lat = tuple(d["lateral"]) if d.get("lateral") else None
    return CharacterSpec(family, d["root"], lat, dict(d.get("joints", {})), dict(d.get("groups", {})), cols)


def _fallback_spec(skeleton: Skeleton) -> CharacterSpec:
    rules = _load("fallback")["rules"]
    offs = np.asarray(skeleton.offsets, dtype=np.float64)
    root = skeleton.names[0]
    kinds, groups, cols = {}, {}, []
    for j, name in enumerate(skeleton.names):
        kids = skeleton.children(j)
        bone = np.linalg.norm(offs[kids], axis=-1).max() if kids else 0.0
        if j > 0 and kids and bone < 1e-4:
            kinds[name] = "fixed"           # zero-length bone (e.g. CMU's LHipJoint): no dof, no collider
            continue
        if j == 0:
            cols.append(ColliderSpec("root", name, "sphere", (name,), (name,), radius=0.12))
            continue
        rule = next(r for r in rules if re.search(r["pattern"], name, re.IGNORECASE))
        shape = rule["shape"]
        if shape == "none":
            kinds[name] = "fixed"
            continue
        if kids:
            frm, to = (name,), tuple(skeleton.names[k] for k in kids)
        else:
            frm, to = (skeleton.names[skeleton.parents[j]],), (name,)
            if shape == "capsule":
                shape = "sphere"
        if shape == "foot" and not kids:
            shape = "sphere"
        cols.append(ColliderSpec(name.lower(), name, shape, frm, to, radius=float(rule.get("radius", 0.05)),
                                 half=tuple(rule.get("half", (0.045,))), toe=float(rule.get("toe", 0.05)),
                                 heel=float(rule.get("heel", 0.05))))
    return CharacterSpec("fallback", root, None, kinds, groups, tuple(cols))

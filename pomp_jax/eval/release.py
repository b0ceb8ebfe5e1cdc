"""Test-split tables only from a released state: the code clean and at a git tag (``--release TAG`` names the
tag and must match), recorded in the table's JSON. The val split (and ``--smoke`` runs on synthetic data) may run
from any state; the record says which."""

from __future__ import annotations

from pomp_jax.errors import PompInputError
from pomp_jax.provenance import code_state, head_tags


def release_record(split: str, release: str | None = None, *, smoke: bool = False, state: dict | None = None,
                   tags: list[str] | None = None) -> dict:
    """{"split", "release": the tag the run is a release of (None: not a release), "tags": the tags at HEAD,
    "code": ``provenance.code_state()``}. Raises ``PompInputError`` when ``release`` is given and is not a tag
    at HEAD of clean code, or when ``split`` is "test" (not ``smoke``) and the code is not clean and tagged.
    ``state`` / ``tags``: the code state and HEAD's tags (default: read from the checkout)."""
    state = code_state() if state is None else state
    tags = head_tags() if tags is None else tags
    clean = state.get("commit") is not None and state.get("dirty") is False
    if release is not None:
        if not clean or release not in (tags or []):
            raise PompInputError(f"--release {release}: the code must be clean and HEAD tagged {release!r} "
                                 f"(HEAD {state.get('commit')}, dirty {state.get('dirty')}, tags {tags})",
                                 field="release")
    elif split == "test" and not smoke:
        if not clean or not tags:
            raise PompInputError("test-split tables are run only from a released state: commit, tag HEAD and "
                                 f"pass --release TAG (HEAD {state.get('commit')}, dirty {state.get('dirty')}, "
                                 f"tags {tags}); use --split val while developing", field="split")
        release = tags[0] if len(tags) == 1 else None
        if release is None:
            raise PompInputError(f"HEAD has several tags {tags}: pass --release TAG", field="release")
    return {"split": split, "release": release, "tags": list(tags or []), "code": state}


__all__ = ["release_record"]

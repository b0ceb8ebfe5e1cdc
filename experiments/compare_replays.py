"""Tracking of two `pomp simulate` runs of the same clips side by side, from their stage records (no
simulation): MPJPE (mm, frame-weighted), clips without a reset and reset frames, per split and content.

    .venv/bin/python experiments/compare_replays.py OLD_DATASET NEW_DATASET [--out table.json]

Use it to measure a change to the character, the PD or the replay: run `pomp simulate` (or `pomp pipeline`)
on a copy of the dataset before and after, then compare. Only clips present in both records are compared.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import run_record  # noqa: E402
from pomp_jax.errors import DatasetError  # noqa: E402


def simulate_record(path: Path) -> tuple[dict, dict]:
    """(manifest clips, simulate stage's per-clip records made with the stage's own config hash: a replay still
    under way, or one resumed on another dataset's copy, keeps older records until it redoes their clips) of a
    prepared dataset folder."""
    f = Path(path) / "manifest.json"
    if not f.exists():
        raise DatasetError("no manifest.json: not a prepared dataset", path=f)
    m = json.loads(f.read_text())
    rec = m.get("stages", {}).get("simulate", {}).get("clips")
    if not rec:
        raise DatasetError("the dataset has no simulate stage record (run `pomp simulate` first)", path=f)
    h = m["stages"]["simulate"].get("hash")
    return m["clips"], {n: r for n, r in rec.items() if h is None or r.get("hash", h) == h}


def compare(old: Path, new: Path, splits: tuple[str, ...] | None = None) -> list[dict]:
    """Rows {split, content, clips, frames, old/new mpjpe_mm, old/new clip_success, old/new reset_frames} over the
    clips both records hold (``splits``: only those splits; None: all), per split and content, and per split over
    every content (content "all")."""
    _, a = simulate_record(old)
    clips, b = simulate_record(new)
    groups: dict[tuple[str, str], list] = {}
    for name, rb in b.items():
        if name not in a or name not in clips:
            continue
        info = clips[name]
        if splits is not None and str(info.get("split")) not in splits:
            continue
        key = (str(info.get("split")), str(info.get("labels", {}).get("content") or info.get("content") or "?"))
        groups.setdefault(key, []).append((a[name]["mpjpe_mm"], rb["mpjpe_mm"], a[name]["failures"],
                                           rb["failures"], rb["frames"]))
    rows = []
    for split in sorted({s for s, _ in groups}):           # each split's contents, then all of them ("all")
        for content in sorted(c for s, c in groups if s == split):
            rows.append(_row(split, content, groups[(split, content)]))
        rows.append(_row(split, "all", [v for (s, _), vals in groups.items() if s == split for v in vals]))
    return rows


def _row(split: str, content: str, vals: list) -> dict:
    """One table row of (old mpjpe, new mpjpe, old failures, new failures, frames) per clip: frame-weighted MPJPE."""
    r = np.asarray(vals, np.float64)
    w = r[:, 4]
    return {"split": split, "content": content, "clips": len(r), "frames": int(w.sum()),
            "old_mpjpe_mm": float(np.average(r[:, 0], weights=w)), "new_mpjpe_mm": float(np.average(r[:, 1], weights=w)),
            "old_clip_success": float((r[:, 2] == 0).mean()), "new_clip_success": float((r[:, 3] == 0).mean()),
            "old_reset_frames": int(r[:, 2].sum()), "new_reset_frames": int(r[:, 3].sum())}


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--splits", nargs="+", default=None, metavar="SPLIT",
                    help="only these splits (e.g. train val: keep the test split for the final tables)")
    ap.add_argument("--out", default=None, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = compare(Path(args.old), Path(args.new), tuple(args.splits) if args.splits else None)
    print("| split | content | clips | frames | MPJPE old (mm) | MPJPE new (mm) | clips w/o reset old | new | "
          "reset frames old | new |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['split']} | {r['content']} | {r['clips']} | {r['frames']} | {r['old_mpjpe_mm']:.1f} | "
              f"{r['new_mpjpe_mm']:.1f} | {100 * r['old_clip_success']:.1f} % | {100 * r['new_clip_success']:.1f} % | "
              f"{r['old_reset_frames']} | {r['new_reset_frames']} |")
    if args.out:
        rec = {**run_record(args, argv, "compare_replays.py"), "old": str(args.old), "new": str(args.new),
               "splits": args.splits, "rows": rows}
        Path(args.out).write_text(json.dumps(rec, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main()

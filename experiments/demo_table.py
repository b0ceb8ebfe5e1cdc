"""Several ``pomp demo`` runs side by side, read from their ``metrics.json`` (no simulation): controller, root bound,
seed, when the run starts, falls (the first frame with the root below half its standing height, and how many such
frames), progress along the path, cross-track error, the external wrench outside the push,
frames per second.

    .venv/bin/python experiments/demo_table.py RUN_DIR_OR_METRICS_JSON [...] [--labels A B ...] [--out table.json]

Each argument is a demo's output folder (its ``metrics.json``) or the file itself. ``--out`` writes the rows, each
with the run's own command and code state (``metrics.json``'s), plus this script's run record.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import run_record, write_json  # noqa: E402

HEADER = ("| run | controller | root bound | seed | run from | fell (first frame) | fallen frames | progress (m) | "
          "cross-track (m) | wrench > 5 % outside the push | frames/s |")


def row(path: Path, label: str | None = None) -> dict:
    """The table's cells of one demo's ``metrics.json`` (``path``: the file or its folder)."""
    from pomp_jax.errors import DatasetError
    f = path / "metrics.json" if path.is_dir() else path
    if not f.exists():
        raise DatasetError("no metrics.json: not a pomp demo output", path=f)
    m = json.loads(f.read_text())
    c = m["per_character"][0]
    follow = m["path_following"]["mean"]
    ew = (m.get("external_wrench") or {}).get("outside_push") or {}
    command = m.get("command") or ""
    run_from = None
    if "--run-from" in command.split():
        words = command.split()
        run_from = float(words[words.index("--run-from") + 1])
    return {"run": label or f.parent.name, "controller": m.get("controller"), "root_bound": m.get("root_bound"),
            "seed": m.get("seed"), "run_from": run_from, "fell": c["fell"], "first_fall_frame": c["first_fall_frame"],
            "fallen_frames": c.get("fallen_frames"),
            "frames": m["frames"], "progress_m": follow["progress_m"], "path_length_m": follow["path_length_m"],
            "cross_track_mean_m": follow["cross_track_mean_m"], "wrench_share_above": ew.get("share_above"),
            "frames_per_second": m.get("frames_per_second"), "model": m.get("model"), "command": command,
            "code": m.get("code")}


def markdown(rows: list[dict]) -> str:
    lines = [HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    for r in rows:
        fell = f"yes ({r['first_fall_frame']})" if r["fell"] else "no"
        share = "-" if r["wrench_share_above"] is None else f"{100 * r['wrench_share_above']:.1f} %"
        rf = "default" if r["run_from"] is None else f"{r['run_from']:g}"
        lines.append(f"| {r['run']} | {r['controller']} | {r['root_bound']} | {r['seed']} | {rf} | {fell} | "
                     f"{r['fallen_frames']} of {r['frames']} | "
                     f"{r['progress_m']:.1f} of {r['path_length_m']:.1f} | {r['cross_track_mean_m']:.2f} | {share} | "
                     f"{r['frames_per_second']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--labels", nargs="*", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.labels and len(args.labels) != len(args.runs):
        raise SystemExit(f"demo_table.py: {len(args.labels)} labels for {len(args.runs)} runs")
    rows = [row(p, args.labels[i] if args.labels else None) for i, p in enumerate(args.runs)]
    print(markdown(rows))
    if args.out:
        write_json({**run_record(args, argv, "demo_table.py"), "rows": rows}, args.out, echo=False)
    return rows


if __name__ == "__main__":
    main()

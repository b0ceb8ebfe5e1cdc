"""``pomp prepare SRC... OUT``: argument parsing for the data stage (``motion.dataset.prepare``)."""

from __future__ import annotations

import argparse
import re

from pomp_jax.errors import PompInputError
from pomp_jax.motion.dataset import PrepareConfig, PreparedDataset, describe, prepare, read_label_map
from pomp_jax.motion.limits import DEFAULT_LIMITS, InputLimits
from pomp_jax.motion.shards import record_path, shard_argument


def _auto_or_positive(flag: str, auto, what: str):
    """argparse type for ``flag``: 'auto' (-> ``auto``) or a number > 0 (``what`` names it in the error)."""
    def parse(text: str):
        if text == "auto":
            return auto
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected 'auto' or {what}, got {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"{flag} must be > 0, got {v}")
        return v

    return parse


_scale = _auto_or_positive("--scale", None, "a number of metres per unit")
_onto_scale = _auto_or_positive("--onto-scale", "auto", "a positive number")


def add_prepare_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="+", help="one or more sources, in order: a folder of .bvh files and/or DeepMimic "
                   "motion files (JSON with \"Frames\"), one such file, or a .tar/.tar.xz archive of .bvh files")
    p.add_argument("out", help="output dataset folder (created; re-running resumes)")
    p.add_argument("--fps", type=float, default=60.0, help="target frame rate (default 60, as the paper)")
    p.add_argument("--scale", type=_scale, default=None,
                   help="metres per source length unit, or 'auto' (default: detect from character height)")
    p.add_argument("--fps-override", type=float, default=None,
                   help="use this source frame rate instead of the files' Frame Time")
    p.add_argument("--mirror", action="store_true", help="also write left/right mirrored copies")
    p.add_argument("--labels", default=None,
                   help="JSON label map {clip name: {\"content\": ..., \"style\": ...}} (overrides names)")
    p.add_argument("--label-pattern", default=None,
                   help="regex on clip names with named groups content/style (default: Bandai-Namco names)")
    p.add_argument("--limit", type=int, default=None, help="only the first N source clips")
    p.add_argument("--deepmimic-character", default=None,
                   help="DeepMimic character file for the DeepMimic motions (default: characters/NAME.txt beside "
                        "or above the motions folder, e.g. ../characters/humanoid3d.txt)")
    p.add_argument("--onto", default=None, metavar="REFERENCE",
                   help="retarget clips of another skeleton onto this training skeleton: a .bvh file or a "
                        "prepared dataset folder (e.g. OUT itself); see docs/data.md")
    p.add_argument("--onto-map", default=None, help="skeleton map JSON (default: the shipped maps)")
    p.add_argument("--onto-scale", type=_onto_scale, default="auto",
                   help="factor on the retargeted source's positions, or 'auto' (default: stature ratio)")
    d = DEFAULT_LIMITS
    p.add_argument("--max-joints", type=int, default=d.max_joints,
                   help=f"fail a clip with more joints (default {d.max_joints})")
    p.add_argument("--max-depth", type=int, default=d.max_depth,
                   help=f"fail a clip whose hierarchy is nested deeper (default {d.max_depth})")
    p.add_argument("--max-channels", type=int, default=d.max_channels,
                   help=f"fail a clip with more channels in all (default {d.max_channels})")
    p.add_argument("--max-line-chars", type=int, default=d.max_line_chars,
                   help=f"fail a BVH file with a longer line (default {d.max_line_chars})")
    p.add_argument("--max-frames", type=int, default=d.max_frames,
                   help=f"fail a clip with more frames, as stored or after resampling (default {d.max_frames})")
    p.add_argument("--shard", type=shard_argument, default=None, metavar="K/N",
                   help="prepare only shard K's share (K = 0..N-1) of the clips, recorded in OUT/shards/; run once "
                        "more without --shard when every shard is done, to merge (docs/usage.md)")
    p.add_argument("--no-progress", action="store_true")


def cmd_prepare(args: argparse.Namespace) -> int:
    extra = {}
    if args.label_pattern:
        try:
            re.compile(args.label_pattern)
        except re.error as e:
            raise PompInputError(f"not a regular expression ({e})", field="--label-pattern") from None
        extra["label_pattern"] = args.label_pattern
    cfg = PrepareConfig(target_fps=args.fps, scale=args.scale, fps_override=args.fps_override, mirror=args.mirror,
                        **extra)
    try:
        limits = InputLimits(max_joints=args.max_joints, max_depth=args.max_depth, max_channels=args.max_channels,
                             max_line_chars=args.max_line_chars, max_frames=args.max_frames)
    except ValueError as e:
        raise PompInputError(str(e), field="--max-*") from None
    label_map = read_label_map(args.labels) if args.labels else None
    summary = prepare(args.src, args.out, cfg, progress=not args.no_progress, limit=args.limit,
                      label_map=label_map, deepmimic_character=args.deepmimic_character, onto=args.onto,
                      onto_map=args.onto_map, onto_scale=args.onto_scale, limits=limits, shard=args.shard)
    print(f"prepared {summary.written} clips ({summary.frames} frames), skipped {summary.skipped} already done, "
          f"{len(summary.failed)} failed, in {summary.seconds:.1f} s")
    for f in summary.failed:
        print(f"  FAILED {f['source']}: {f['error']}")
    if args.shard is not None:
        print(f"shard {args.shard}: recorded in {record_path(args.out, 'prepare', args.shard)}; when every shard "
              "is done, run this command once without --shard to merge")
        return 0
    if summary.merged_shards:
        print(f"merged {len(summary.merged_shards)} shard records" + (
            f" ({len(summary.incomplete_shards)} unfinished: their remaining clips prepared here)"
            if summary.incomplete_shards else ""))
    print(describe(PreparedDataset(args.out)))
    return 0

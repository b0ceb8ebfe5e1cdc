"""A scale for Table 1's FMD: the same encoder, split and clip subset, scoring controlled degradations of the
clips' own mocap instead of generated motion.

``evaluate`` scores the generated 1 s windows of the ``--characters`` evaluated clips (after the warmup mask)
against all windows of the split; its ``fmd_mocap`` scores the same clips' mocap, the sampling floor. This
script builds the mocap of those clips exactly as ``evaluate`` does (``clip_controls``: the clip moved to start
at the origin, cut or padded to ``--frames``, ``EvalConfig().warmup_s`` masked), applies one change at a time
to the world joint positions and scores the windows with the same ``motion_windows`` arithmetic:

- identity (must equal Table 1's mocap row), a random subset of its windows (the sample-size bias of the
  rows with fewer windows), the evaluated clips of the other splits (real motion, other clips);
- slowed playback (0.75x, 0.5x, 0.35x: positions resampled in time with a cubic spline, the character covers the
  path more slowly and the clip lasts longer), faster playback (1.5x), time-reversed playback;
- i.i.d. Gaussian jitter of every joint coordinate (0.1, 0.3, 1, 3 cm), a Gaussian low-pass in time (0.05 s, 0.1 s);
- a sliding statue (the clip's mean root-frame pose carried along its real root path and heading), the pose
  motion in place (the root path removed, the heading kept), a left-right mirror, and the windows of one
  content only (scored against the whole split);
- the encoder's input, per frame [root-frame positions (J*3) | velocities (J*3)], with a block replaced by the
  encoder's training mean (0 after its input normalisation): positions only, velocities only, the root
  joint's velocity only;
- with ``--generated NAME=CHECKPOINT`` (and ``--dynamics``, as Table 1): the model's rollout scored as
  generated (Table 1's number) and low-passed in time, to see how much of its FMD is high-frequency content.

Every row also gives the windows' mean horizontal root speed and the RMS change of the joint velocities per
second (high-frequency content), both read from the encoder's input.

    .venv/bin/python experiments/fmd_scale.py [DATASET] [--fmd-encoder ENC] [--split test] [--characters 16]
        [--frames 300] [--table1 experiments/results/table1.json] [--generated NAME=CKPT ...] [--dynamics]
        [--out JSON] [--figure PNG]
    .venv/bin/python experiments/fmd_scale.py --smoke
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from common import RESULTS, add_common_arguments, output_paths, run_record, smoke_setup, write_json  # noqa: E402

NAME = "fmd_scale"
DEFAULT_DATASET = "/tmp/default2"
DEFAULT_ENCODER = "/tmp/default/models/fmd_encoder.npz"
SUBSET_DRAWS = 10


# ----------------------------------------------------------------------------------------- degradations
def time_stretch(world: np.ndarray, speed: float) -> np.ndarray:
    """Playback at ``speed`` (0.5 = half speed) of world positions (F, J, 3): cubic-spline resampling at
    original frame times k * speed, k = 0 .. (F-1)/speed. Returns (F', J, 3)."""
    from scipy.interpolate import CubicSpline

    n = len(world)
    t = np.arange(int(np.floor((n - 1) / speed + 1e-9)) + 1) * speed
    return CubicSpline(np.arange(n), world, axis=0)(np.minimum(t, n - 1))


def jitter(world: np.ndarray, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """I.i.d. Gaussian noise of ``sigma_m`` metres on every joint coordinate of every frame."""
    return world + rng.normal(0.0, sigma_m, world.shape)


def low_pass(world: np.ndarray, sigma_s: float, fps: float) -> np.ndarray:
    """Gaussian filter in time (sigma ``sigma_s`` seconds, edges held) of positions (F, J, 3), or of a
    batch (B, F, J, 3) along its frame axis."""
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(world, sigma_s * fps, axis=world.ndim - 3, mode="nearest")


def statue(clip: dict) -> np.ndarray:
    """World positions of the clip's mean root-frame pose carried along its root path and heading."""
    from pomp_jax.eval.clips import clip_world_positions

    pos = np.asarray(clip["positions"], np.float64)
    return clip_world_positions(dict(clip, positions=np.broadcast_to(pos.mean(0), pos.shape)))


def in_place(clip: dict) -> np.ndarray:
    """World positions with the root path removed (root-frame pose turned by the clip's heading, at the
    origin): the pose motion without the root translation."""
    from pomp_jax.eval.clips import clip_world_positions

    return clip_world_positions(dict(clip, root_position=np.zeros_like(np.asarray(clip["root_position"]))))


def mirrored(world: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """Left-right mirror (x -> -x, joints swapped with their twins): ``canonical.mirror``'s effect on FK."""
    return world[:, perm] * np.array([-1.0, 1.0, 1.0])


# ------------------------------------------------------------------------------------------- the clips
def clip_worlds(ds, names: list[str]) -> list[np.ndarray]:
    """Full-length world positions (F_i, J, 3) of each clip, moved to start at the origin (as
    ``eval.clips.clip_controls``)."""
    from pomp_jax.eval.clips import clip_world_positions

    out = []
    for n in names:
        c = ds.clip(n, ["positions", "root_position", "root_yaw"])
        w = clip_world_positions(c)
        rp = np.asarray(c["root_position"], np.float64)[0]
        w[..., 0] -= rp[0]
        w[..., 2] -= rp[2]
        out.append(w)
    return out


def crop(seqs: list[np.ndarray], frames: int, warmup: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, frames, J, 3) positions padded with each sequence's last frame, and the metric mask (B, frames):
    frames inside the sequence after ``warmup`` frames (``eval.clips.metric_mask``)."""
    b, j = len(seqs), seqs[0].shape[1]
    world = np.zeros((b, frames, j, 3), np.float32)
    mask = np.zeros((b, frames), bool)
    t = np.arange(frames)
    for i, s in enumerate(seqs):
        world[i] = s[np.minimum(t, len(s) - 1)]
        mask[i] = (t < len(s)) & (t >= warmup)
    return world, mask


class Scale:
    """The evaluated clips of a split and the scoring arithmetic of ``evaluate``'s FMD block."""

    def __init__(self, ds, scorer, split: str, characters: int | None, frames: int | None):
        from pomp_jax.eval.clips import clip_controls, metric_mask, select_eval_clips
        from pomp_jax.eval.config import EvalConfig
        from pomp_jax.motion.canonical import mirror_pairs, root_joint
        from pomp_jax.motion.features import FeatureConfig, across_pairs, left_right_pairs

        self.ds, self.scorer, self.fps = ds, scorer, float(ds.fps)
        self.cfg = EvalConfig(split=split, frames=frames, characters=characters)
        self.names = select_eval_clips(ds, split, characters)
        sk = ds.skeleton()
        # clip_controls reads only these layout fields; no model is needed for the mocap
        lay = SimpleNamespace(n_gait=0, n_style=0, num_joints=sk.num_joints)
        self.batch = clip_controls(ds, self.names, frames, self.cfg, lay)
        self.mask = metric_mask(self.batch, self.cfg.warmup_s)
        self.frames = int(self.batch.mask.shape[1])
        self.warmup = int(round(self.cfg.warmup_s * self.fps))
        self.root = root_joint(sk)
        # the encoder reads its cfg.joints only: the root's place among them (windows are (N, T, 6 J'))
        self.win_root = list(scorer.joints).index(self.root) if scorer.joints else self.root
        self.pairs = across_pairs(sk, self.batch.world[0], left_right_pairs(list(sk.names)))
        self.perm = np.asarray(mirror_pairs(list(sk.names)))
        self.smooth = float(ds.manifest["prepare_config"].get("features", {}).get(
            "facing_smoothing_s", FeatureConfig().facing_smoothing_s))
        self.clips = [ds.clip(n, ["positions", "root_position", "root_yaw", "content"]) for n in self.names]
        self.worlds = clip_worlds(ds, self.names)
        self.content = [ds.manifest["clips"][n].get("labels", {}).get("content") for n in self.names]
        again, _ = crop(self.worlds, self.frames, self.warmup)
        if not np.allclose(again, self.batch.world, atol=1e-4):
            raise AssertionError("the clips rebuilt from the dataset differ from eval.clips.clip_controls' mocap")

    def windows(self, world: np.ndarray, mask: np.ndarray) -> np.ndarray:
        from pomp_jax.eval.scoring import motion_windows

        return motion_windows(world, mask, self.fps, self.root, self.pairs, self.scorer.window,
                              self.scorer.stride, self.smooth, self.scorer.joints)

    def identity_windows(self) -> np.ndarray:
        """The windows of ``evaluate``'s ``fmd_mocap``: ``batch.world`` under the metric mask."""
        return self.windows(self.batch.world, self.mask)

    def seq_windows(self, seqs: list[np.ndarray], keep: list[bool] | None = None) -> np.ndarray:
        """Windows of per-clip sequences (F_i, J, 3) seen through the same frame budget and warmup."""
        if keep is not None:
            seqs = [s for s, k in zip(seqs, keep) if k]
        if not seqs:
            return np.zeros((0, self.scorer.window, self.batch.world.shape[2] * 6), np.float32)
        return self.windows(*crop(seqs, self.frames, self.warmup))


def degradation_windows(sc: Scale, seed: int) -> dict[str, tuple[str, Callable[[], np.ndarray]]]:
    """{row name: (group, thunk -> windows (N, T, D))}, identity first."""
    rng = np.random.default_rng(seed)
    fps = sc.fps
    j = len(sc.scorer.joints) or sc.batch.world.shape[2]
    ident = sc.identity_windows()
    mean = np.asarray(sc.scorer.params["norm"]["mean"], np.float32)

    def feat_only(keep: np.ndarray) -> Callable[[], np.ndarray]:
        def f():
            w = ident.copy()
            w[..., ~keep] = mean[~keep]
            return w
        return f

    pos = np.zeros(6 * j, bool)
    pos[: 3 * j] = True
    root_vel = np.zeros(6 * j, bool)
    root_vel[3 * j + 3 * sc.win_root: 3 * j + 3 * sc.win_root + 3] = True
    rows: dict[str, tuple[str, Callable[[], np.ndarray]]] = {"identity (Table 1 mocap row)": ("real", lambda: ident)}
    rows["speed 0.75x"] = ("timing", lambda: sc.seq_windows([time_stretch(w, 0.75) for w in sc.worlds]))
    rows["speed 0.5x"] = ("timing", lambda: sc.seq_windows([time_stretch(w, 0.5) for w in sc.worlds]))
    rows["speed 0.35x"] = ("timing", lambda: sc.seq_windows([time_stretch(w, 0.35) for w in sc.worlds]))
    rows["speed 1.5x"] = ("timing", lambda: sc.seq_windows([time_stretch(w, 1.5) for w in sc.worlds]))
    rows["time-reversed"] = ("timing", lambda: sc.seq_windows([w[::-1].copy() for w in sc.worlds]))
    rows["jitter 0.1 cm"] = ("noise", lambda: sc.seq_windows([jitter(w, 0.001, rng) for w in sc.worlds]))
    rows["jitter 0.3 cm"] = ("noise", lambda: sc.seq_windows([jitter(w, 0.003, rng) for w in sc.worlds]))
    rows["jitter 1 cm"] = ("noise", lambda: sc.seq_windows([jitter(w, 0.01, rng) for w in sc.worlds]))
    rows["jitter 3 cm"] = ("noise", lambda: sc.seq_windows([jitter(w, 0.03, rng) for w in sc.worlds]))
    rows["low-pass 0.05 s"] = ("noise", lambda: sc.seq_windows([low_pass(w, 0.05, fps) for w in sc.worlds]))
    rows["low-pass 0.1 s"] = ("noise", lambda: sc.seq_windows([low_pass(w, 0.1, fps) for w in sc.worlds]))
    rows["mirrored"] = ("pose", lambda: sc.seq_windows([mirrored(w, sc.perm) for w in sc.worlds]))
    rows["sliding statue (mean pose on the root path)"] = ("pose", lambda: sc.seq_windows(
        [_moved(statue(c), c) for c in sc.clips]))
    rows["in place (root path removed)"] = ("pose", lambda: sc.seq_windows([in_place(c) for c in sc.clips]))
    for content in sorted({c for c in sc.content if c}):
        keep = [c == content for c in sc.content]
        rows[f"{content} clips only"] = ("content", lambda keep=keep: sc.seq_windows(sc.worlds, keep))
    rows["input: positions only (velocities at encoder mean)"] = ("input", feat_only(pos))
    rows["input: velocities only (positions at encoder mean)"] = ("input", feat_only(~pos))
    rows["input: root velocity only (rest at encoder mean)"] = ("input", feat_only(root_vel))
    return rows


def _moved(world: np.ndarray, clip: dict) -> np.ndarray:
    rp = np.asarray(clip["root_position"], np.float64)[0]
    out = world.copy()
    out[..., 0] -= rp[0]
    out[..., 2] -= rp[2]
    return out


def window_stats(windows: np.ndarray, root: int, fps: float) -> dict[str, float | None]:
    """Physical reading of encoder windows (N, T, 6 J): the mean horizontal root speed (m/s) and the RMS
    frame-to-frame change of the joint velocities times fps (m/s^2, high-frequency content)."""
    if len(windows) == 0:
        return {"root_speed": None, "accel_rms": None}
    j = windows.shape[2] // 6
    vel = windows[..., 3 * j:].reshape(windows.shape[0], windows.shape[1], j, 3).astype(np.float64)
    speed = float(np.mean(np.linalg.norm(vel[:, :, root, [0, 2]], axis=-1)))
    return {"root_speed": speed, "accel_rms": float(np.sqrt(np.mean(np.diff(vel, axis=1) ** 2)) * fps)}


def generated_windows(sc: "Scale", spec: str, dynamics: bool, seed: int) -> dict[str, tuple[str, Callable]]:
    """Rows of a model's rollout (``evaluate`` with Table 1's settings; ``spec`` NAME=CHECKPOINT): as
    generated (Table 1's windows), and low-passed in time (0.05 s, 0.1 s) under the same mask."""
    from dataclasses import replace

    from pomp_jax.eval.scoring import evaluate
    from pomp_jax.kinematic.io import load_model

    name, path = spec.split("=", 1) if "=" in spec else (Path(spec).stem, spec)
    kind = load_model(path)[2]["model"]
    cfg = replace(sc.cfg, use_dynamics=dynamics and kind != "pfnn", seed=seed)
    r = evaluate(path, sc.ds, cfg, scorer=sc.scorer, log=print)
    world, mask = np.asarray(r["_rollout"].positions, np.float64), np.asarray(r["_mask"], bool)
    win = r["_windows"]
    rows = {f"generated {name}": ("generated", lambda: win)}
    for sig in (0.05, 0.1):
        rows[f"generated {name}, low-pass {sig:g} s"] = (
            "generated", lambda sig=sig: sc.windows(low_pass(world, sig, sc.fps).astype(np.float32), mask))
    return rows


def subset_floor(scorer, windows: np.ndarray, n: int, draws: int, seed: int) -> float | None:
    """Mean FMD of ``draws`` random n-subsets of ``windows`` (the sampling floor at n windows)."""
    import jax.numpy as jnp

    from pomp_jax.eval.metrics import fmd

    if n < 2 or n >= len(windows):
        return None
    rng = np.random.default_rng(seed)
    feats = scorer.embed(windows)
    vals = [float(fmd(jnp.asarray(feats[rng.choice(len(feats), n, replace=False)]), jnp.asarray(scorer.real)))
            for _ in range(draws)]
    return float(np.mean(vals))


def other_split_rows(ds, scorer, split: str, characters: int | None, frames: int | None) -> dict[str, dict]:
    """FMD of the evaluated clips of every other split (real motion of other clips) against ``split``."""
    out = {}
    for other in ("val", "train", "test"):
        if other == split or not ds.clip_names(other):
            continue
        sc = Scale(ds, scorer, other, characters, frames)
        w = sc.identity_windows()
        mix = Counter(f"{c}" for c in sc.content)
        out[f"{len(sc.names)} {other} clips (real, other clips)"] = {
            "group": "real", "fmd": scorer.score(w), "windows": int(len(w)), "contents": dict(sorted(mix.items())),
            "_stats": window_stats(w, sc.win_root, sc.fps)}
    return out


def shared_windows(ds, split: str, windows: np.ndarray, stride_seconds: float, tol: float = 0.1,
                   joints: tuple[int, ...] = ()) -> int:
    """How many of ``windows`` (N, T, D) are, within ``tol`` (max abs, metres or m/s), one of the split's own
    reference windows (``dataset_windows``): the identity row scores mostly the reference against itself."""
    from pomp_jax.eval.clips import recorded_clips
    from pomp_jax.eval.fmd_encoder import dataset_windows

    real, _ = dataset_windows(ds, split, seconds=windows.shape[1] / float(ds.fps), stride_seconds=stride_seconds,
                              joints=joints or None, names=recorded_clips(ds, split))
    if real.shape[1:] != windows.shape[1:]:
        return 0
    return int(sum(np.abs(real - w[None]).max(axis=(1, 2)).min() < tol for w in windows))


def generated_rows(path: Path | None) -> dict[str, float]:
    """{row: FMD} of a table1 JSON (generated rows and the mocap row), {} when absent."""
    if path is None or not Path(path).exists():
        return {}
    r = json.loads(Path(path).read_text())
    return {k: v["fmd"] for k, v in r.get("rows", {}).items() if isinstance(v.get("fmd"), (int, float))}


def figure(rows: dict, gen: dict[str, float], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in rows if rows[n].get("fmd") is not None]
    vals = [max(rows[n]["fmd"], 1e-3) for n in names]
    groups = sorted({rows[n]["group"] for n in names})
    colors = dict(zip(groups, plt.cm.tab10.colors))
    fig, ax = plt.subplots(figsize=(10, 0.28 * len(names) + 1.4))
    y = np.arange(len(names))[::-1]
    ax.barh(y, vals, color=[colors[rows[n]["group"]] for n in names])
    ax.set_yticks(y, names, fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("FMD (log scale; same encoder, split and clips as Table 1)", fontsize=8)
    for k, (name, v) in enumerate(gen.items()):
        if name.startswith("mocap"):
            continue
        ax.axvline(v, color="k", ls=("--", ":", "-.")[k % 3], lw=1, label=f"Table 1 {name}: {v:.0f}")
    if gen:
        ax.legend(fontsize=7, loc="upper right")
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.tick_params(axis="x", labelsize=7)
    fig.subplots_adjust(left=0.34, right=0.98, top=0.99, bottom=0.6 / (0.28 * len(names) + 1.4))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    from pomp_jax.errors import PompInputError
    from pomp_jax.eval.scoring import load_fmd_scorer
    from pomp_jax.eval.report import markdown_table
    from pomp_jax.motion.dataset import PreparedDataset

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?", default=DEFAULT_DATASET, help=f"prepared dataset (default {DEFAULT_DATASET})")
    ap.add_argument("--fmd-encoder", default=DEFAULT_ENCODER, help=f"default {DEFAULT_ENCODER}")
    ap.add_argument("--split", default="test")
    ap.add_argument("--characters", type=int, default=16, help="clips evaluated (Table 1: 16)")
    ap.add_argument("--frames", type=int, default=300, help="frames per clip (Table 1: 300)")
    ap.add_argument("--seed", type=int, default=0, help="jitter and subset draws")
    ap.add_argument("--table1", default=None,
                    help="Table 1 JSON whose FMD rows are drawn on the plot and whose mocap row is checked against "
                         "identity (default experiments/results/table1.json; smoke: WORK/table1.json)")
    ap.add_argument("--generated", nargs="*", default=[], metavar="NAME=CHECKPOINT",
                    help="also score these models' rollouts (Table 1's settings), raw and low-passed")
    ap.add_argument("--dynamics", action="store_true", help="with --generated: POMP rows with the dynamic module")
    add_common_arguments(ap, NAME)
    args = ap.parse_args(argv)
    if args.smoke:
        ds, _, enc = smoke_setup(args, models=(), encoder=True)
        args.characters, args.frames = None, None          # all 3 test clips, the longest clip (table1 --smoke)
        args.table1 = args.table1 or str(Path(args.work) / "table1.json")
    else:
        ds, enc = PreparedDataset(args.dataset), Path(args.fmd_encoder)
        if not enc.exists():
            raise PompInputError("no FMD encoder (train one with `pomp fmd-encoder`)", path=enc)
    args.table1 = args.table1 or str(RESULTS / "table1.json")
    out, fig = output_paths(args, NAME)
    scorer = load_fmd_scorer(enc, ds, args.split)
    sc = Scale(ds, scorer, args.split, args.characters, args.frames)
    print(f"{len(sc.names)} {args.split} clips x {sc.frames} frames, {len(scorer.real)} real windows of the split "
          f"({len(ds.clip_names(args.split))} clips)", flush=True)
    rows: dict[str, dict] = {}
    ident = None
    todo = degradation_windows(sc, args.seed)
    for spec in args.generated:
        todo.update(generated_windows(sc, spec, args.dynamics, args.seed))
    for name, (group, make) in todo.items():
        w = make()
        if ident is None:
            ident = w
        rows[name] = {"group": group, "fmd": scorer.score(w), "windows": int(len(w)),
                      "floor_same_n": subset_floor(scorer, ident, len(w), SUBSET_DRAWS, args.seed),
                      **window_stats(w, sc.win_root, sc.fps)}
        print(f"  {name}: {rows[name]}", flush=True)
        if name.startswith("identity"):
            half = len(w) // 2
            rows[f"identity, random {half} of its windows (mean of {SUBSET_DRAWS})"] = {
                "group": "real", "fmd": subset_floor(scorer, ident, half, SUBSET_DRAWS, args.seed),
                "windows": half}
            for k, v in other_split_rows(ds, scorer, args.split, args.characters, args.frames).items():
                stats = v.pop("_stats")
                rows[k] = dict(v, floor_same_n=subset_floor(scorer, ident, v["windows"], SUBSET_DRAWS, args.seed),
                               **stats)
    floor = rows["identity (Table 1 mocap row)"]["fmd"]
    shared = shared_windows(ds, args.split, ident, sc.cfg.stride_seconds, joints=scorer.joints)
    print(f"{shared} of the {len(ident)} identity windows are windows of the reference set (within 0.1)")
    for r in rows.values():
        r["x_floor"] = None if r["fmd"] is None or not floor else r["fmd"] / floor
    gen = generated_rows(args.table1)
    check = {}
    if "mocap (same clips)" in gen:
        check = {"table1_fmd_mocap": gen["mocap (same clips)"], "identity_fmd": floor,
                 "matches": bool(abs(gen["mocap (same clips)"] - floor) < 0.01)}
        print(f"identity {floor:.4f} vs Table 1 mocap row {gen['mocap (same clips)']:.4f}")
    cols = ["fmd", "x_floor", "windows", "floor_same_n", "root_speed", "accel_rms"]
    heads = {"fmd": "FMD", "x_floor": "x identity", "windows": "windows", "floor_same_n": "floor at same N",
             "root_speed": "root speed (m/s)", "accel_rms": "accel RMS (m/s²)"}
    fmts = {"x_floor": "{:.1f}", "floor_same_n": "{:.2f}", "root_speed": "{:.2f}", "accel_rms": "{:.1f}"}
    table = markdown_table(rows, columns=cols, headers=heads, formats=fmts, row_header="Mocap of the same clips")
    print(table)
    contents = dict(sorted(Counter(str(c) for c in sc.content).items()))
    res = {"experiment": NAME, "contents": contents, **run_record(args, argv, "fmd_scale.py"), "dataset": str(ds.path),
           "split": args.split, "fmd_encoder": str(enc), "clips": sc.names, "frames": sc.frames,
           "warmup_s": sc.cfg.warmup_s, "real_windows": int(len(scorer.real)),
           "identity_windows_in_reference": shared, "rows": rows,
           "generated": {k: v for k, v in gen.items() if not k.startswith("mocap")}, "identity_check": check,
           "table": table, "figure": str(fig)}
    figure(rows, res["generated"], fig)
    write_json(res, out, echo=False)
    print(f"wrote {out} and {fig}")
    return res


if __name__ == "__main__":
    main()

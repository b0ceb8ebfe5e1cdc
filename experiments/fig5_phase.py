"""Validation of a trained stage-1 PAE on a prepared real dataset (docs/phase.md, "Validation on Bandai-2").

    .venv/bin/python experiments/fig5_phase.py DATASET [--model DATASET/models/pae.npz] [--split test]
        [--stride 2] [--figures docs/figures] [--json OUT.json] [--clip NAME]

Measures on the clips of ``--split`` (held out from training):
1. reconstruction error (eq. 6) of the windows centred on every ``stride``-th frame, against the zero predictor;
2. on walk and run clips: the dominant channel's frequency (median over frames whose 2 s window lies inside
   the clip) against the gait-cycle frequency from the ``contacts`` array (touch-downs per second of each
   foot; one touch-down per foot per cycle) and the step frequency (twice that), share within 10 %;
3. the fraction of frames whose dominant-channel phase moves with the expected sign (s falls as time
   advances under the paper's a sin(2 pi (f t - s)));
and draws docs/figures/phase_fig5.png (one channel's learned and parameterised curves, frequency and shift
over a walk-turn-left clip) and docs/figures/phase_manifold.png (pe_x against pe_y per channel, coloured by
content label).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "experiments"))

from common import write_json  # noqa: E402

from pomp_jax.motion.dataset import PreparedDataset  # noqa: E402
from pomp_jax.motion.features import foot_joints  # noqa: E402
from pomp_jax.phase.data import dataset_source  # noqa: E402
from pomp_jax.phase.io import default_model_path  # noqa: E402
from pomp_jax.phase.evaluate import (clip_phase_parameters, foot_cycle_frequencies, foot_sides,  # noqa: E402
                                     phase_sign_fraction, reconstruction_error)
from pomp_jax.phase.io import load_model  # noqa: E402
from pomp_jax.phase.pae import pae_apply  # noqa: E402
from pomp_jax.phase.window import normalise, velocity_windows  # noqa: E402

GAITS = ("walk", "run")


def _content(ds, name: str) -> str:
    return ds.manifest["clips"][name]["labels"].get("content", "?")


def evaluate(ds, params, cfg, stats, split: str, stride: int) -> tuple[dict, dict]:
    t0 = time.perf_counter()
    rec = reconstruction_error(params, cfg, dataset_source(ds, cfg, stats, split, stride), stats)
    rec["seconds"] = time.perf_counter() - t0
    sk = ds.skeleton()
    sides = foot_sides([sk.names[i] for i in foot_joints(sk)])
    H = cfg.half_frames
    per_clip = {}
    for n in ds.clip_names(split):
        c = ds.clip(n, ["velocities", "contacts"])
        p = clip_phase_parameters(params, cfg, stats, c["velocities"])
        F = len(c["velocities"])
        valid = np.arange(H, F - H) if F > 2 * H + 1 else np.arange(F)
        per_clip[n] = {"content": _content(ds, n), "p": p, "valid": valid,
                       "cycle": foot_cycle_frequencies(c["contacts"], sides, ds.fps)}
    gait = {n: r for n, r in per_clip.items() if r["content"] in GAITS}
    amp = np.mean(np.concatenate([r["p"]["a"][r["valid"]] for r in gait.values()]), 0)
    dom = int(np.argmax(amp))
    rows = []
    for n, r in gait.items():
        cyc = [v for v in r["cycle"].values() if v is not None]
        if not cyc:
            continue
        cycle = float(np.mean(cyc))
        f = np.median(r["p"]["f"][r["valid"]], 0)                        # (C,)
        rows.append({"clip": n, "content": r["content"], "cycle_hz": cycle, "f": f.tolist(),
                     "sign": phase_sign_fraction(r["p"]["s"][r["valid"], dom])})
    f_all = np.array([r["f"] for r in rows])                               # (N, C)
    cycle = np.array([r["cycle_hz"] for r in rows])
    res = {"split": split, "reconstruction": rec, "gait_clips": len(rows), "channel_amplitudes": amp.tolist(),
           "dominant_channel": dom, "by_content": {}}
    for label in GAITS + ("all",):
        m = np.array([label in ("all", r["content"]) for r in rows])
        if not m.any():
            continue
        fd = f_all[m, dom]
        res["by_content"][label] = {
            "clips": int(m.sum()), "cycle_hz_median": float(np.median(cycle[m])),
            "dominant_f_median": float(np.median(fd)),
            "ratio_to_cycle_median": float(np.median(fd / cycle[m])),
            "within10_cycle": float(np.mean(np.abs(fd / cycle[m] - 1) <= 0.1)),
            "within10_step": float(np.mean(np.abs(fd / (2 * cycle[m]) - 1) <= 0.1)),
            "per_channel_within10_cycle": np.mean(np.abs(f_all[m] / cycle[m, None] - 1) <= 0.1, 0).tolist(),
            "per_channel_within10_step": np.mean(np.abs(f_all[m] / (2 * cycle[m, None]) - 1) <= 0.1, 0).tolist(),
            "sign_fraction_median": float(np.median([r["sign"] for r, k in zip(rows, m) if k])),
            "sign_fraction_mean": float(np.mean([r["sign"] for r, k in zip(rows, m) if k])),
        }
    return res, per_clip


def figure5(ds, params, cfg, stats, name: str, per_clip: dict, dom: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = ds.clip(name, ["velocities", "contacts", "root_velocity"])
    r = per_clip.get(name) or {"p": clip_phase_parameters(params, cfg, stats, c["velocities"])}
    p = r["p"]
    F = len(c["velocities"])
    t = np.arange(F) / ds.fps
    mid = F // 2
    w = np.asarray(normalise(velocity_windows(np.asarray(c["velocities"], np.float32), cfg.fps, cfg.window_seconds,
                                              frames=[mid]), stats), np.float32)
    out = pae_apply(params, cfg, jnp.asarray(w))
    tw = np.asarray(cfg.times())
    fig, ax = plt.subplots(4, 1, figsize=(7, 8.5), sharex=False)
    ax[0].plot(tw, np.asarray(out["latent"][0, :, dom]), label="learned latent")
    ax[0].plot(tw, np.asarray(out["signal"][0, :, dom]), "--", label="parameterised a sin(2π(ft−s))+b")
    ax[0].set(xlabel="window time (s)", title=f"{name}: channel {dom} at t = {mid / ds.fps:.2f} s")
    ax[0].legend(fontsize=7)
    C = p["f"].shape[1]
    for ch in range(C):
        ax[1].plot(t, p["f"][:, ch], lw=2.0 if ch == dom else 0.8, label=f"ch {ch}")
    cyc = [v for v in (r.get("cycle") or {}).values() if v is not None]
    if cyc:
        ax[1].axhline(np.mean(cyc), color="k", ls=":", label="gait cycle (contacts)")
        ax[1].axhline(2 * np.mean(cyc), color="gray", ls=":", label="step (contacts)")
    ax[1].set(ylabel="frequency (Hz)")
    ax[1].legend(fontsize=6, ncol=4)
    ax[2].plot(t, np.mod(p["s"][:, dom] + 0.5, 1) - 0.5, ".", ms=2, label=f"shift s, ch {dom}")
    ax[2].plot(t, p["a"][:, dom], label=f"amplitude a, ch {dom}")
    ax[2].set(ylabel="cycles / amplitude")
    ax[2].legend(fontsize=7)
    ax[3].plot(t, c["root_velocity"][:, 2], label="yaw rate (rad/s)")
    ax[3].plot(t, np.hypot(c["root_velocity"][:, 0], c["root_velocity"][:, 1]), label="root speed (m/s)")
    for k in range(c["contacts"].shape[1]):
        on = c["contacts"][:, k] > 0.5
        ax[3].fill_between(t, -0.2 - 0.15 * k, -0.1 - 0.15 * k, where=on, step="mid", alpha=0.6)
    ax[3].set(xlabel="clip time (s)", ylabel="root / contacts")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def manifold(per_clip: dict, path: Path, per_label: int = 400, seed: int = 0) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    labels = sorted({r["content"] for r in per_clip.values()})
    pts = {}
    for lab in labels:
        a = np.concatenate([r["p"]["a"][r["valid"]] for r in per_clip.values() if r["content"] == lab])
        s = np.concatenate([r["p"]["s"][r["valid"]] for r in per_clip.values() if r["content"] == lab])
        idx = rng.choice(len(a), min(per_label, len(a)), replace=False)
        pts[lab] = (a[idx] * np.cos(2 * np.pi * s[idx]), a[idx] * np.sin(2 * np.pi * s[idx]))
    C = next(iter(pts.values()))[0].shape[1]
    fig, ax = plt.subplots(1, C, figsize=(2.6 * C, 3.0))
    cmap = plt.get_cmap("tab10")
    for ch in range(C):
        for i, lab in enumerate(labels):
            ax[ch].scatter(pts[lab][0][:, ch], pts[lab][1][:, ch], s=1.5, color=cmap(i % 10), label=lab)
        ax[ch].set(title=f"channel {ch}", xlabel="pe_x", ylabel="pe_y" if ch == 0 else None, aspect="equal")
    ax[-1].legend(fontsize=6, markerscale=5, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--model", default=None)
    ap.add_argument("--split", default="test")
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--figures", default=str(REPO / "docs" / "figures"))
    ap.add_argument("--json", default=None)
    ap.add_argument("--clip", default=None, help="clip for Fig. 5 (default: first walk-turn-left of the split)")
    args = ap.parse_args(argv)
    ds = PreparedDataset(args.dataset)
    model = Path(args.model) if args.model else default_model_path(ds.path, False)
    params, cfg, stats, meta = load_model(model)
    res, per_clip = evaluate(ds, params, cfg, stats, args.split, args.stride)
    res["model"] = str(model)
    res["history"] = meta.get("history")
    figs = Path(args.figures)
    figs.mkdir(parents=True, exist_ok=True)
    name = args.clip or next((n for n, r in per_clip.items() if r["content"] == "walk-turn-left"),
                             next(iter(per_clip)))
    figure5(ds, params, cfg, stats, name, per_clip, res["dominant_channel"], figs / "phase_fig5.png")
    manifold(per_clip, figs / "phase_manifold.png")
    res["figure_clip"] = name
    write_json(res, args.json)
    return res


if __name__ == "__main__":
    main()

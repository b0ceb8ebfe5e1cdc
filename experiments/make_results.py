"""Write docs/results.md from the experiments' JSON results (experiments/results/*.json by default).

Each section shows our table beside the paper's, the command, data, hardware and date of the run, and a
warning banner when the run was a ``--smoke`` run (tiny synthetic data and untrained models) or used small
models. Nothing in docs/results.md is typed by hand: the reading notes below each table are written from the same
JSON (results_notes.py), so every number on the page comes from a result file.

    .venv/bin/python experiments/make_results.py [JSON ...] [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import MODEL_NAMES, PAPER, REPO, RESULTS  # noqa: E402
from results_notes import (NOTES, REFERENCE_ROWS, fmd_scale_note, pct, seeds_note, table3_note,  # noqa: E402
                           why_note)

from pomp_jax.sim.wrench import THRESHOLD  # noqa: E402

ATTRIBUTION = (
    "Data: the Bandai-Namco-Research-Motiondataset (CC BY-NC 4.0, (c) 2022 Bandai Namco Research Inc.), the "
    "CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu, funded by NSF EIA-0196217) and DeepMimic's "
    "motion clips (MIT, (c) 2018 Xue Bin Peng), as described in docs/data.md; smoke runs use the project's "
    "procedural synthetic walks (pomp_jax/motion/synthetic.py).")

TITLES = {"table1": "Table 1: motion quality and cost", "table2": "Table 2: foot penetration on complex terrain",
          "table3": "Table 3: tracking success and MPJPE of the replay",
          "fig3": "Fig. 3: obstacle at frame 40 (DM / PEM ablation)",
          "fig4": "Fig. 4: simulated vs target velocity with and without PEM"}
ORDER = ("table1", "fmd_scale", "table2", "table3", "fig3", "fig4", "ablation", "impulse_inputs", "recognition")
REQUIRED = ("table1", "table2", "table3", "fig3", "fig4")      # listed under "Not run yet" when missing
ELSEWHERE = {"controller_study": "docs/physics.md (experiments/controller_study.py --render)"}   # not on this page


def _provenance(r: dict) -> list[str]:
    hw = r.get("hardware", {})
    runs = [x for x in r.get("runs") or [] if isinstance(x, dict) and x.get("command")]
    cmds = ([f"- command: `{x['command']}` (seeds {', '.join(str(v) for v in x.get('seeds', []))}, {x.get('date')})"
             for x in runs] if runs else [f"- command: `{r.get('command', '?')}`"])
    lines = cmds + [f"- dataset: `{r.get('dataset', '?')}`",
             f"- hardware: {hw.get('cpu', '?')}, {hw.get('cores', '?')} cores, JAX {hw.get('jax', '?')} "
             f"({hw.get('device', '?')}); run {r.get('date', '?')}"]
    code, rel = r.get("code") or {}, r.get("release") or {}
    if code.get("commit"):
        lines.append(f"- code: commit {code['commit'][:10]}" + (" with uncommitted changes" if code.get("dirty") else "")
                     + (f", release {rel['release']}" if rel.get("release") else ", not a release"))
    if r.get("fmd_encoder"):
        lines.append(f"- FMD encoder: `{r['fmd_encoder']}`")
    seen = {}
    for d in r.get("details", {}).values():
        if isinstance(d, dict) and d.get("checkpoint") and d["checkpoint"] not in seen:
            pr = d.get("pairs") or {}
            seen[d["checkpoint"]] = (f"{d.get('model')}, {d.get('n_params', 0):,} parameters, trained on "
                                     f"{pr.get('clips', '?')} clips / {pr.get('pairs', '?')} pairs, phase inputs "
                                     f"{pr.get('phase', '?')}")
    for path, what in seen.items():
        lines.append(f"- checkpoint `{path}`: {what}")
    return lines


def _ordering(r: dict) -> list[str]:
    """Which model is best on each metric, read from the rows (lower is better)."""
    rows = {k: v for k, v in r.get("rows", {}).items() if not k.startswith(REFERENCE_ROWS)}
    out = []
    for key, label in (("fmd", "FMD"), ("foot_skating", "foot skating"), ("penetration", "penetration"),
                       ("collider_penetration", "collider penetration")):
        vals = {k: v[key] for k, v in rows.items() if isinstance(v.get(key), (int, float))}
        if len(vals) >= 2:
            order = sorted(vals, key=vals.get)
            out.append(f"{label}: " + " < ".join(f"{k} ({vals[k]:.3g})" for k in order))
    ref = next((v for k, v in r.get("rows", {}).items() if k.startswith("mocap")), None)
    text = ["Measured ordering (lower is better): " + "; ".join(out) + "."] if out else []
    if ref and ref.get("foot_skating") is not None:
        text.append(f"The mocap of the same clips has foot skating {ref['foot_skating']:.3g} m/s"
                    + (f" and FMD {ref['fmd']:.3g} (the sampling floor of this encoder and clip subset)"
                       if ref.get("fmd") is not None else "") + ".")
    return [" ".join(text), ""] if text else []


def _banner(r: dict) -> list[str]:
    if r.get("smoke"):
        return ["> **SMOKE RUN**: tiny synthetic dataset and tiny untrained (or barely trained) models. These "
                "numbers only show that the pipeline runs; they say nothing about POMP.", ""]
    return ["> **Small run**: CPU-sized models and a subset of the split (see the command); not the paper's "
            "setting.", ""]


def _placement(rows: dict, value: float) -> str:
    """Which degraded-mocap rows a generated FMD lies between."""
    ref = sorted(((v["fmd"], k) for k, v in rows.items()
                  if v.get("group") != "generated" and isinstance(v.get("fmd"), (int, float))))
    below = [r for r in ref if r[0] <= value]
    above = [r for r in ref if r[0] > value]
    parts = ([f"above {below[-1][1]} ({below[-1][0]:.0f})"] if below else []) + \
            ([f"below {above[0][1]} ({above[0][0]:.0f})"] if above else [])
    return " and ".join(parts)


def fmd_scale_section(r: dict) -> list[str]:
    """The ``experiments/fmd_scale.py`` subsection under Table 1."""
    out = ["### Reading Table 1's FMD: degraded mocap on the same encoder", ""] + _banner(r)
    out += [r["table"].rstrip(), ""]
    gen = r.get("generated") or {}
    if gen:
        out += ["Table 1's generated rows on this scale: " + "; ".join(
            f"{k} ({v:.0f}) lies {_placement(r['rows'], v)}" for k, v in gen.items()) + ".", ""]
    chk = r.get("identity_check") or {}
    if chk:
        out += [f"Identity check: {chk['identity_fmd']:.4f} here against {chk['table1_fmd_mocap']:.4f} in Table 1's "
                f"mocap row ({'same windows' if chk['matches'] else 'MISMATCH'}).", ""]
    out += [fmd_scale_note(r), ""]
    if r.get("figure"):
        out += [figure_line(r), ""]
    return out + _provenance(r) + [""]


WRENCH_NOTE = ("External wrench on the root (`sim/wrench.py`): every force on the free joint that is neither a "
               "contact nor gravity (today the residual root force / torque), per physics step; |F| / (m g) and "
               f"|tau| / (m g x 1 m), mean and share of steps above {100 * THRESHOLD:g} %, outside the user's pushes "
               "(the push windows apart). \"none\": a row without a simulator.")
ABOVE = f"ext. > {100 * THRESHOLD:g} %"


def wrench_cells(ew) -> dict:
    """Table cells of an ``external_wrench`` summary (``sim.wrench.external_wrench_summary``); None: a row
    without a simulator."""
    keys = ("ext. F/mg", "ext. tau/mg·m", f"{ABOVE} (steps)", f"{ABOVE} in push")
    if ew is None:
        return dict.fromkeys(keys, "none")
    o, p = ew["outside_push"], ew["push"]
    num = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    return dict(zip(keys, (num(o["force_mean"]), num(o["torque_mean"]), pct(o["share_above"]),
                           pct(p["share_above"]) if p["steps"] else "-")))


def wrench_table(details: dict, title: str = "External wrench on the root") -> list[str]:
    """A table of the rows of ``details`` (row name -> result dict) that carry ``external_wrench`` (the key may
    hold None); [] when none does."""
    from pomp_jax.eval.report import markdown_table

    rows = {k: wrench_cells(d["external_wrench"]) for k, d in (details or {}).items()
            if isinstance(d, dict) and "external_wrench" in d}
    if not rows:
        return []
    return [f"{title}:", "", markdown_table(rows, row_header="row").rstrip(), "", WRENCH_NOTE, ""]


def seeds_section(table1: dict | None, seed_runs: list[dict]) -> list[str]:
    """Table 1's learned rows over training seeds: seed 0 from ``table1``, the others from
    ``experiments/results/seeds/table1_seed<k>.json`` (same script, other checkpoints)."""
    from pomp_jax.eval.report import markdown_table

    if table1 is None or not seed_runs:
        return []
    same = lambda r: (r.get("dataset"), r.get("split")) == (table1.get("dataset"), table1.get("split"))  # noqa: E731
    other = [r for r in seed_runs if not same(r)]
    seed_runs = [r for r in seed_runs if same(r)]
    if not seed_runs:
        return ["### Table 1 over training seeds", "",
                f"Not rerun for this Table 1 (dataset {table1.get('dataset')}, split {table1.get('split')}): the seed "
                "runs in experiments/results/seeds/ are on " + ", ".join(sorted({f"{r.get('dataset')} ({r.get('split')})"
                                                                                for r in other}))
                + ", so their rows are not compared with it.", ""]
    rows, values = {}, {}
    for r in [table1] + seed_runs:
        for model, d in r.get("details", {}).items():
            if not isinstance(d, dict) or "fmd" not in d:
                continue
            seed = d.get("training_seed")
            name = MODEL_NAMES.get(model, model)
            rows[f"{name}, training seed {'?' if seed is None else seed}"] = {
                "FMD": round(d["fmd"], 1), "foot skating (m/s)": round(d["foot_skating"], 3),
                "jerk (m/s^3)": round(d["jerk"]) if d.get("jerk") is not None else "-",
                "success": f"{100 * d['success_rate']:.1f} %" if d.get("success_rate") is not None else "-",
                "MPJPE (mm)": round(d["mpjpe_mm"], 1) if d.get("mpjpe_mm") is not None else "-",
                "root path error (m)": round(d["root_path_error_m"], 2),
                **(wrench_cells(d["external_wrench"]) if d.get("external_wrench") else {})}
            values.setdefault(name, []).append(d)
    stats = {}
    for model, ds_ in values.items():
        if len(ds_) > 1:
            cell = {}
            for key, label, nd in (("fmd", "FMD", 1), ("foot_skating", "foot skating (m/s)", 3),
                                   ("jerk", "jerk (m/s^3)", 0)):
                v = [d[key] for d in ds_ if d.get(key) is not None]
                if len(v) == len(ds_):
                    m, sd = float(np.mean(v)), float(np.std(v, ddof=1))
                    stats.setdefault(model, {})[key] = (m, sd)
                    cell[label] = f"{m:.{nd}f} ± {sd:.{nd}f}"
            rows[f"{model}, mean ± sd of {len(ds_)} seeds"] = cell
    rows = dict(sorted(rows.items(), key=lambda kv: kv[0].split(",")[0]))
    out = ["### Table 1 over training seeds", "", seeds_note(rows), "",
           markdown_table(rows, row_header="model, seed").rstrip(), ""] + seed_orderings(stats) + [""]
    for x in seed_runs:
        out += [f"- `{x['command']}`" + (f" ({x['date']})" if x.get("date") else "")]
    return out + [""]


def seed_orderings(stats: dict) -> list[str]:
    """Per measure, the models ordered by their mean over training seeds, and whether each gap between neighbours
    is larger than twice the larger of their seed standard deviations (issue 22's margin)."""
    out = []
    for key, label in (("fmd", "FMD"), ("foot_skating", "foot skating"), ("jerk", "jerk")):
        have = {m: v[key] for m, v in stats.items() if key in v}
        if len(have) < 2:
            continue
        order = sorted(have, key=lambda m: have[m][0])
        parts = []
        for a, b in zip(order, order[1:]):
            gap, sd = have[b][0] - have[a][0], max(have[a][1], have[b][1])
            parts.append(f"{a} < {b} by {gap:.3g} ({'more' if gap > 2 * sd else 'less'} than twice the seed sd "
                         f"{sd:.3g})")
        out.append(f"- {label}, mean over seeds (lower is better): " + "; ".join(parts) + ".")
    return out


def table3_section(runs: list[dict]) -> list[str]:
    """Table 3 from one ``table3_tracking.py`` JSON per split (train / val / test), beside the paper's."""
    from pomp_jax.eval.report import markdown_table

    order = {"train": 0, "val": 1, "test": 2}
    runs = sorted(runs, key=lambda r: order.get(r.get("split"), 9))
    out = [f"## {TITLES['table3']}", ""]
    if any(r.get("smoke") for r in runs):
        out += _banner({"smoke": True})
    rows = {}
    for r in runs:
        label = r["split"] + (f" (every {r['every']}th clip)" if r.get("every", 1) > 1 else "")
        for g in r["summary"]:
            if g["content"] in ("ALL",):
                continue
            rows[f"{label}, {g['content']}, bound {g['bound']:g}"] = {
                "clips": g["clips"], "frames": g["frames"], "success": f"{100 * g['clip_success']:.1f} %",
                "MPJPE (mm)": round(g["mpjpe_mm"], 1), "frame success": f"{100 * g['frame_success']:.2f} %",
                **(wrench_cells(g["external_wrench"]) if "external_wrench" in g else {})}
    out += ["Ours:", "", markdown_table(rows, row_header="split, content, root bound").rstrip(), ""]
    if any("external_wrench" in g for r in runs for g in r["summary"]):
        out += [WRENCH_NOTE, ""]
    paper = {k: {"success": f"{100 * v['success_rate']:.0f} %", "MPJPE (mm)": v["mpjpe_mm"]}
             for k, v in PAPER["table3"].items()}
    out += ["Paper (AMASS):", "", markdown_table(paper, row_header="Paper").rstrip(), "", table3_note(runs), ""]
    for r in runs:
        out += [f"- {r['split']}: `{r['command']}`" + (f" ({r['date']})" if r.get("date") else "")]
    out += [""]
    return out


SPREAD_LABELS = {"fmd": "FMD", "foot_skating": "foot skating (m/s)", "collider_penetration": "collider penetration",
                 "floating": "floating", "root_path_error_m": "root path error (m)",
                 "success_rate": "tracking success", "mpjpe_mm": "tracking MPJPE (mm)"}


def spread_section(after: dict) -> list[str]:
    """The closed loop's spread over sampler seeds before and after a refactor (experiments/loop_spread.py with
    ``--reference``): per metric the reference seeds' mean and range, the new run's, and whether the new mean lies
    in the reference range widened by the script's margin."""
    comp = after.get("comparison") or {}
    ref = after.get("reference_metrics") or {}
    ev = after.get("evaluated") or {}
    lines = ["## The loop's spread over sampler seeds, before and after the issue-18 move", "",
             f"The same checkpoints ({ev.get('checkpoint')}) on {ev.get('clips')} clips of the {after.get('split', 'val')} "
             f"split of {ev.get('dataset')} x {ev.get('frames')} frames, closed loop with C MuJoCo, FMD encoder "
             f"{ev.get('fmd_encoder')}, sampler seeds {', '.join(str(s) for s in after.get('seeds', []))}: "
             f"the reference (before) ran on commit {after.get('reference_commit')}, the new run on "
             f"{after.get('evaluated_commit') or (after.get('code') or {}).get('commit', '?')[:7]}. \"within\": the new mean lies in the reference's "
             f"range widened by {after.get('margin')} x its width.", "",
             "| metric | before: mean [range] | after: mean [range] | within |", "|---|---:|---:|---|"]
    for k, c in comp.items():
        r = ref.get(k, {})
        lines.append(f"| {SPREAD_LABELS.get(k, k)} | {r.get('mean', float('nan')):.4g} [{c['reference_range'][0]:.4g}, "
                     f"{c['reference_range'][1]:.4g}] | {c['new_mean']:.4g} [{c['new_range'][0]:.4g}, "
                     f"{c['new_range'][1]:.4g}] | {'yes' if c['within'] else 'no'} |")
    srcs = after.get("sources") or []
    lines += ["", f"- command: `{after.get('command')}` ({after.get('date')}); each seed is a `pomp eval ... --split "
              f"{after.get('split', 'val')} --characters {ev.get('clips')} --frames {ev.get('frames')} --dynamics "
              "--seed S` (the `command` of its JSON, listed under `sources`" + (f": {len(srcs)} files" if srcs else "")
              + "); the dataset is `pomp prepare` of the default model's source clips (docs/usage.md, \"The default "
              "model\"), then `pomp simulate DATASET --split val` and `pomp fmd-encoder DATASET "
              "DATASET/models/fmd_encoder.npz`", ""]
    return lines


ABLATION_COLUMNS = (("fmd", "FMD", "{:.1f}", False), ("foot_skating", "foot skating (m/s)", "{:.3f}", False),
                    ("jerk", "jerk (m/s^3)", "{:.0f}", False), ("success_rate", "tracking success", "pct", True),
                    ("ext_share_above", f"{ABOVE} (steps outside pushes)", "pct", False),
                    ("ext_force_mean", "ext. F/mg (outside pushes)", "{:.3f}", False))


def _with_force(row: dict) -> dict:
    """An ablation row with the mean / range of the outside-push external force (from its per-seed wrench)."""
    vals = [((w or {}).get("outside_push") or {}).get("force_mean") for w in (row.get("external_wrench") or {}).values()]
    ok = bool(vals) and all(v is not None for v in vals)
    return dict(row, mean={**row["mean"], "ext_force_mean": sum(vals) / len(vals) if ok else None},
                range={**row["range"], "ext_force_mean": [min(vals), max(vals)] if ok else None})


def _cell(v, fmt: str) -> str:
    return "-" if v is None else (pct(v) if fmt == "pct" else fmt.format(v))


def _mean_range(row: dict, key: str, fmt: str) -> str:
    m, rg = row["mean"].get(key), row["range"].get(key)
    if m is None:
        return "-"
    return _cell(m, fmt) + ("" if rg is None or rg[0] == rg[1] else f" [{_cell(rg[0], fmt)}, {_cell(rg[1], fmt)}]")


def ablation_margins(r: dict, defaults: str = "defaults") -> list[str]:
    """Per metric, the defaults' mean against every other row's (the difference, and whether it is outside the
    two rows' seed ranges), read from the ablation JSON."""
    rows = {k: _with_force(v) for k, v in r["rows"].items()}
    if defaults not in rows:
        return []
    d = rows[defaults]
    out = []
    for key, label, fmt, higher in ABLATION_COLUMNS:
        if d["mean"].get(key) is None:
            continue
        others = {k: v for k, v in rows.items() if k != defaults and v["mean"].get(key) is not None}
        if not others:
            continue
        sep = {k: v["range"][key][0] > d["range"][key][1] or v["range"][key][1] < d["range"][key][0]
               for k, v in others.items()}
        better = [k for k, v in others.items() if (v["mean"][key] > d["mean"][key]) == higher
                  and v["mean"][key] != d["mean"][key]]
        parts = [f"{k} " + (f"{100 * (v['mean'][key] - d['mean'][key]):+.1f} points" if fmt == "pct"
                            else f"{v['mean'][key] - d['mean'][key]:+.3g}") + (" (seed ranges apart)" if sep[k] else "")
                 for k, v in others.items()]
        if all(v["mean"][key] == d["mean"][key] for v in others.values()):
            verdict = "every row the same"
        elif not better:
            apart = [k for k in others if sep[k]]
            verdict = "the defaults are the best row" + (
                f" (seed ranges apart from {', '.join(apart)})" if apart else ", every margin within the seed ranges")
        else:
            verdict = "better than the defaults: " + ", ".join(
                f"{k} ({'seed ranges apart' if sep[k] else 'within the seed ranges'})" for k in better)
        out.append(f"- {label}: defaults {_cell(d['mean'][key], fmt)}; " + "; ".join(parts) + f": {verdict}.")
    return out


def _apart_margins(row: dict, d: dict) -> tuple[list[str], list[str]]:
    """(measures where ``row`` is better than the defaults ``d``, where worse), on the motion measures (FMD,
    skating, jerk, success), counting only margins with the two rows' seed ranges apart."""
    better, worse = [], []
    for key, label, _, higher in ABLATION_COLUMNS[:4]:
        a, b = row["mean"].get(key), d["mean"].get(key)
        if a is None or b is None:
            continue
        if row["range"][key][0] > d["range"][key][1] or row["range"][key][1] < d["range"][key][0]:
            (better if (a > b) == higher else worse).append(label)
    return better, worse


def ablation_verdicts(r: dict, repeats: list[dict] | None = None, defaults: str = "defaults") -> list[str]:
    """Per row against the defaults in each training seed's run that has it (``r`` and its ``repeats``): where it
    is better and where worse with the seed ranges apart; a row beats the defaults when it is better on more of
    the motion measures than worse in every run that has it. Ends with whether the defaults are the measured
    best."""
    runs = [r] + list(repeats or [])
    if defaults not in r["rows"] or len(r["rows"]) < 2:
        return []
    out, beaten = [], rows_beating_defaults(r, repeats, defaults)
    for name in (k for k in r["rows"] if k != defaults):
        parts = []
        for run in runs:
            if name not in run["rows"] or defaults not in run["rows"]:
                continue
            better, worse = _apart_margins(run["rows"][name], run["rows"][defaults])
            seed = run["rows"][defaults].get("training_seed")
            parts.append((f"training seed {seed}: " if len(runs) > 1 else "")
                         + f"better on {', '.join(better) or 'none'}, worse on {', '.join(worse) or 'none'}")
        out.append(f"- {name}: " + "; ".join(parts) + (": it beats the defaults." if name in beaten else "."))
    head = ["Each row against the defaults on the motion measures (FMD, foot skating, jerk, tracking success), "
            "counting only margins with the two rows' seed ranges apart" + (", in each training seed's run that "
                                                                         "has the row" if len(runs) > 1 else "")
            + "; a row beats the defaults when it is better on more of them than worse, in every such run:", ""]
    tail = ["", "The defaults are the measured best: no row beats them." if not beaten else
            f"The defaults are not the measured best: {', '.join(beaten)} beat them."]
    return head + out + tail + [""]


def rows_beating_defaults(r: dict, repeats: list[dict] | None = None, defaults: str = "defaults") -> list[str]:
    """The rows of the ablation ``r`` that beat the defaults (``ablation_verdicts``' rule) in every run of ``r``
    and its ``repeats`` that has them."""
    out = []
    for name in (k for k in r["rows"] if k != defaults):
        runs = [x for x in [r] + list(repeats or []) if name in x["rows"] and defaults in x["rows"]]
        if all(len(b) > len(w) for b, w in (_apart_margins(x["rows"][name], x["rows"][defaults]) for x in runs)):
            out.append(name)
    return out


def same_setting_repeats(main: dict, repeats: list[dict]) -> list[dict]:
    """The ablation repeats (other training seeds) on the main run's dataset, split, clips and frames."""
    return [r for r in repeats if r.get("dataset") == main.get("dataset") and r.get("split") == main.get("split")
            and r.get("clips") == main.get("clips") and r.get("frames") == main.get("frames")]


def _repo_path(path: str) -> str:
    """A file path as the same string on every checkout: the part from the package folder on when it lies in one
    (``/any/clone/pomp_jax/assets/x.npz`` and ``pomp_jax/assets/x.npz`` agree), else the resolved path."""
    parts = Path(path).parts
    if "pomp_jax" in parts:
        return "/".join(parts[len(parts) - 1 - parts[::-1].index("pomp_jax"):])
    return str((REPO / path).resolve() if not Path(path).is_absolute() else Path(path).resolve())


def defaults_spread(r: dict, spread: dict | None) -> list[str]:
    """The defaults over more sampler seeds, from the spread run (experiments/loop_spread.py) when it evaluated the
    same checkpoint, dataset, clip count and frames."""
    ev = (spread or {}).get("evaluated") or {}
    kin = ((r.get("model_files") or {}).get("kinematic") or {}).get("path")
    same = (ev.get("checkpoint") and kin and _repo_path(ev["checkpoint"]) == _repo_path(kin)
            and ev.get("dataset") == r.get("dataset") and ev.get("clips") == len(r.get("clips", []))
            and ev.get("frames") == r.get("frames") and spread.get("split") == r.get("split"))
    if not same:
        return []
    m = spread.get("metrics") or {}
    parts = [f"{label} {_cell(m[key]['min'], fmt)}-{_cell(m[key]['max'], fmt)}" for key, label, fmt, _ in
             ABLATION_COLUMNS if key in m]
    return [f"The defaults over {len(spread.get('seeds', []))} sampler seeds ({', '.join(str(x) for x in spread.get('seeds', []))}; "
            "the loop-spread run of the same checkpoint, clips and frames, experiments/results/spread/after.json): "
            + ", ".join(parts) + ". A row whose mean lies inside these ranges is not told apart from the defaults "
            "by this measurement.", ""]


def ablation_section(r: dict, spread: dict | None = None, repeats: list[dict] | None = None) -> list[str]:
    """The ``experiments/ablation.py`` table: each departure from the paper off alone, all off, the ones not
    measured, the mocap of the same clips, and the defaults' margins."""
    from pomp_jax.eval.report import markdown_table

    seeds = r.get("seeds", [])
    out = ["## The loop's departures from the paper, on and off", ""] + _banner(r)
    files = r.get("model_files") or {}
    kin = (files.get("kinematic") or {})
    out += [f"{len(r.get('clips', []))} clips of the {r.get('split')} split x {r.get('frames')} frames, closed loop "
            f"with C MuJoCo, model `{kin.get('path')}` (sha256 {str(kin.get('sha256'))[:12]}), sampler seeds "
            f"{', '.join(str(x) for x in seeds)}: each of the loop's choices switched alone from its default (a "
            "departure from the paper off; the orthogonality penalty, which follows the paper by default, on cosines "
            "instead), and the inference-time departures all off (the paper's loop as written). Cells: mean over "
            "the seeds [min, max].", ""]
    table = {}
    for name, row in r["rows"].items():
        row = _with_force(row)
        sw = row.get("switched") or {}
        label = ", ".join(f"{k} -> {v}" for k, v in sw.items()) or "(the loop's defaults)"
        table[name] = {"switched": label + (" (retrained)" if row.get("retrained") else ""),
                       **{label: _mean_range(row, key, fmt) for key, label, fmt, _ in ABLATION_COLUMNS}}
    for name, why in (r.get("not_measured") or {}).items():
        table[name] = {"switched": "not measured: " + why,
                       **{label: "not measured" for _, label, _, _ in ABLATION_COLUMNS}}
    m = r.get("mocap") or {}
    table["mocap (same clips)"] = {"switched": "-", **{label: _cell(m.get(key), fmt) if key in m else "-"
                                                            for key, label, fmt, _ in ABLATION_COLUMNS}}
    out += [markdown_table(table, row_header="row").rstrip(), ""]
    margins = ablation_margins(r)
    if margins:
        out += ["The defaults' margin over each row (the row's mean minus the defaults'; lower is better but for "
                "tracking success):", ""] + margins + [""]
    out += ablation_verdicts(r, same_setting_repeats(r, repeats or []))
    out += defaults_spread(r, spread)
    out += ["What is switched (docs/phase.md, docs/usage.md): `phase_smoothing` the phase-locked filter on the phase "
            "encoding module's output (0: the module's output as it is); `window_mode` the artificial frames of the "
            "inference window (\"hold\": the residual applied unchanged, the paper's reading; \"fade\": ramped "
            "out); `input_clip` the bound on the normalised inputs (None: unclipped). The training-time "
            "rows (`diffusion_weight` the self-distillation term of the kinematic loss, 0: the paper's eq. 5 "
            "alone; `ortho_form` the orthogonality penalty, \"cosine\": mean cos^2(w_i, w_j) instead of the "
            "default \"raw\" <w_i, w_j>^2 as the paper writes it) are measured on a model retrained with the "
            "defaults' recipe and that one switch (rows marked retrained; a row without one is listed as not "
            "measured)."] + retrained_files(r) + [""]
    return out + _provenance(r) + [""]


def retrained_files(r: dict) -> list[str]:
    """One line per retrained ablation row: its checkpoint and hash."""
    out = []
    for name, row in r["rows"].items():
        kin = ((row.get("model_files") or {}).get("kinematic") or {}) if row.get("retrained") else {}
        if kin:
            out.append(f"- {name}: `{kin.get('path')}` (sha256 {str(kin.get('sha256'))[:12]})")
    return [""] + out if out else []


def training_seeds_section(main: dict, repeats: list[dict]) -> list[str]:
    """The ablation's rows over training seeds: the main run and its repeats with checkpoints of other training
    seeds (experiments/results/seeds/ablation_training_seed*.json), the rows every run has; per row and metric the
    mean over the sampler seeds, and whether the row's difference to the defaults keeps its sign in every run."""
    from pomp_jax.eval.report import markdown_table

    runs = [main] + same_setting_repeats(main, repeats)
    if len(runs) < 2:
        return []
    rows = [k for k in main["rows"] if all(k in r["rows"] for r in runs)]
    cols = ABLATION_COLUMNS[:4]
    table = {}
    for r in runs:
        for k in rows:
            row = r["rows"][k]
            table[f"{k}, training seed {row.get('training_seed')}"] = {
                label: _cell(row["mean"].get(key), fmt) for key, label, fmt, _ in cols}
    out = ["### The ablation over training seeds", "",
           f"The rows every run has, each run with the checkpoints of one training seed (same recipe, dataset, "
           f"{len(main.get('clips', []))} clips x {main.get('frames')} frames of the {main.get('split')} split, sampler "
           f"seeds {', '.join(str(x) for x in main.get('seeds', []))}); cells: mean over the sampler seeds.", "",
           markdown_table(table, row_header="row").rstrip(), ""]
    if "defaults" in rows:
        for k in rows:
            if k == "defaults":
                continue
            parts = []
            for key, label, fmt, higher in cols:
                d = [r["rows"][k]["mean"].get(key) - r["rows"]["defaults"]["mean"].get(key) for r in runs
                     if r["rows"][k]["mean"].get(key) is not None and r["rows"]["defaults"]["mean"].get(key) is not None]
                if len(d) == len(runs):
                    better = [(x > 0) == higher and x != 0 for x in d]
                    verdict = ("better in every run" if all(better) else "worse in every run" if not any(better)
                               else "better in some runs, worse in others")
                    parts.append(f"{label} {verdict} ("
                                 + ", ".join(f"{100 * x:+.1f} points" if fmt == "pct" else f"{x:+.3g}" for x in d) + ")")
            out.append(f"- {k} against the defaults of the same training seed: " + "; ".join(parts) + ".")
        out.append("")
    for r in runs[1:]:
        out += [f"- repeat: `{r.get('command')}` (commit {str((r.get('code') or {}).get('commit'))[:10]})"]
    return out + [""]


def impulse_section(r: dict) -> list[str]:
    """The ``experiments/ablation.py --impulses`` table: kinematic-only rows under each impulse input."""
    from pomp_jax.eval.report import markdown_table

    cols = ABLATION_COLUMNS[:3]
    out = ["## Kinematic-only rows: the impulse inputs", ""] + _banner(r)
    out += [f"{len(r.get('clips', []))} clips of the {r.get('split')} split x {r.get('frames')} frames, no simulator: "
            "a checkpoint trained on the replay's contact impulses gets none from the rollout. \"masked\": the "
            "impulse inputs normalised to 0, the training mean (the default since issue 24, as inputs trained as "
            "zeros are masked); \"zeros\": zero impulses normalised as they come (what the tables fed before); "
            "\"inputs unclipped\": PFNN's conditioning before issue 24. Cells: mean over the sampler seeds "
            "[min, max] (PFNN draws nothing: one seed).", ""]
    table = {k: {"impulses trained": v.get("impulses_trained"),
                 **{label: _mean_range(v, key, fmt) for key, label, fmt, _ in cols}} for k, v in r["rows"].items()}
    out += [markdown_table(table, row_header="row").rstrip(), ""]
    by = {}
    for k, v in r["rows"].items():
        by.setdefault(v["checkpoint"], {})[k] = v
    lines = []
    for ckpt, rows in by.items():
        masked = next((v for k, v in rows.items() if "masked" in k and "unclipped" not in k), None)
        for k, v in rows.items():
            if v is masked or masked is None:
                continue
            diffs = ", ".join(f"{label} {v['mean'][key] - masked['mean'][key]:+.3g}" for key, label, _, _ in cols
                              if v["mean"].get(key) is not None and masked["mean"].get(key) is not None)
            lines.append(f"- {k} against masked: {diffs}.")
    if lines:
        out += ["Against the masked row of the same checkpoint:", ""] + lines + [""]
    files = r.get("model_files") or {}
    training = {v["checkpoint"]: v.get("training") or {} for v in r["rows"].values()}
    for label, f in files.items():
        k, t = (f or {}).get("kinematic") or {}, training.get(label, {})
        out.append(f"- {label}: `{k.get('path')}` (sha256 {str(k.get('sha256'))[:12]}"
                   + (f"; {t['n_params']:,} parameters trained {t.get('epochs')} epochs on {t.get('clips')} clips / "
                      f"{t.get('pairs')} pairs of `{t.get('dataset')}`" if t.get("n_params") else "") + ")")
    if r.get("note"):
        out += ["", r["note"]]
    return out + [""] + _provenance(r) + [""]


def recognition_section(r: dict) -> list[str]:
    """The ``experiments/recognition.py`` section: per label set, the share of generated windows recognised as the
    label asked for, per model beside the mocap, and whether every label reaches the target."""
    out = ["## Styles and contents recognised in the generated motion", ""] + _banner(r)
    out += [f"{len(r.get('clips', []))} clips of the {r.get('split')} split x {r.get('frames')} frames"
            + (" (POMP rows in the closed loop with C MuJoCo, PFNN kinematic)" if r.get("dynamics") else
               ", kinematic rollouts")
            + ": each style asked for on every frame in turn, each content on the clips that have it (their own "
              "path, speed and content label); the generated windows classified by the FMD encoder's head for that "
              "label set (docs/metrics.md); cells: the share of windows recognised as the label asked for.", ""]
    for what, table in r["tables"].items():
        met = [m for m, ok in r["target_met"].items() if ok.get(what)]
        wrong = []
        for model, res in (r.get("results") or {}).items():
            for asked, acc in (res.get(what) or {}).get("per_label_accuracy", {}).items():
                conf = {k: v for k, v in ((res[what].get("confusion") or {}).get(asked) or {}).items() if k != asked}
                if acc < r["target"] and conf:
                    top = max(conf, key=conf.get)
                    wrong.append(f"{model} {asked} as {top} ({conf[top]} of {res[what]['windows'][asked]})")
        out += [f"{what.capitalize()}:", "", table.rstrip(), "",
                f"Every {what} recognised in at least {100 * r['target']:.0f} % of the windows: "
                + (", ".join(met) if met else "no model") + "."
                + (" Most frequent wrong label where a label falls short: " + "; ".join(wrong) + "." if wrong else ""),
                ""]
    return out + _provenance(r) + [""]


def section(r: dict, spread: dict | None = None, repeats: list[dict] | None = None) -> list[str]:
    from pomp_jax.eval.report import markdown_table

    name = r["experiment"]
    if name == "fmd_scale":
        return fmd_scale_section(r)
    if name == "ablation":
        return ablation_section(r, spread, repeats)
    if name == "impulse_inputs":
        return impulse_section(r)
    if name == "recognition":
        return recognition_section(r)
    if name == "table3":
        return table3_section(r["runs"])
    out = [f"## {TITLES.get(name, name)}", ""] + _banner(r)
    if name in ("table1", "table2"):
        out += ["Ours:", "", r["table"].rstrip(), ""] + wrench_table(r.get("details"))
        paper = r.get("paper") or PAPER.get(name, {})
        cols = ["fmd", "foot_skating", "runtime_ms", "n_params", "styles"] if name == "table1" else ["penetration"]
        heads = {"fmd": "FMD", "foot_skating": "foot skating", "runtime_ms": "runtime (ms)", "n_params": "#params",
                 "styles": "#styles"}
        out += ["Paper:", "", markdown_table(paper, columns=cols, headers=heads, row_header="Paper").rstrip(), ""]
        out += _ordering(r)
        if r.get("figure"):
            out += [figure_line(r), ""]
    else:
        rows = {}
        for run in r.get("runs", []):
            if "skipped" in run:
                rows[run["variant"]] = {"note": "skipped: " + run["skipped"]}
                continue
            keys = (("crossed", "resets", "penetration_after_40", "collider_penetration_after_40",
                     "foot_skating_after_40") if name == "fig3"
                    else ("gap_40_110", "gap_all", "resets"))
            rows[run["variant"]] = {k: run.get(k) for k in keys}
            if "external_wrench" in run:
                rows[run["variant"]].update(wrench_cells(run["external_wrench"]))
        out += [markdown_table(rows, row_header="Variant").rstrip(), ""]
        if name == "fig4" and len(r.get("seeds", [])) > 1:
            per = {f"seed {sd}": {f"{v}, gap 40-110": g["gap_40_110"] for v, g in gaps.items()}
                   for sd, gaps in r["per_seed"].items()}
            per["mean"] = {f"{v}, gap 40-110": g["gap_40_110"] for v, g in r["mean"].items()}
            out += [f"Over seeds {', '.join(str(x) for x in r['seeds'])} (the table above is seed {r['seeds'][0]}):",
                    "", markdown_table(per, row_header="Seed").rstrip(), ""]
        if r.get("figure"):
            out += [figure_line(r), ""]
    note = NOTES.get(name)
    out += ([note(r), ""] if note else []) + _provenance(r) + [""]
    return out


def summary(runs: dict, ablation_repeats: list[dict] | None = None) -> list[str]:
    """'Where this implementation stands': the paper's aims read off the results (real runs only)."""
    real = {k: v for k, v in runs.items() if not v.get("smoke") and not any(
        r.get("smoke") for r in v.get("runs", []) if isinstance(r, dict))}
    out = []
    t1 = real.get("table1")
    if t1:
        rows = {k: v for k, v in t1["rows"].items() if not k.startswith(REFERENCE_ROWS)}
        for key, label in (("fmd", "FMD"), ("foot_skating", "foot skating")):
            vals = {k: v[key] for k, v in rows.items() if isinstance(v.get(key), (int, float))}
            if "POMP" in vals and len(vals) > 1:
                best = min(vals, key=vals.get) == "POMP"
                order = " < ".join(f"{k} {vals[k]:.3g}" for k in sorted(vals, key=vals.get))
                out.append(f"- Table 1, {label}: {order}: POMP ahead of both baselines: "
                           f"**{'yes' if best else 'no'}**.")
    t2 = real.get("table2")
    if t2:
        pomp = {k: v for k, v in t2["rows"].items() if k.startswith("POMP (")}
        kin = [v["collider_penetration"] for k, v in t2["rows"].items()
               if not k.startswith(("POMP (",) + REFERENCE_ROWS) and isinstance(v.get("collider_penetration"), float)]
        if pomp:
            vals = ", ".join(f"{k} {100 * v.get('collider_penetration', float('nan')):.1f} %" for k, v in pomp.items())
            none = all(v.get("collider_penetration", 1) == 0 for v in pomp.values())
            fewer = kin and max(v.get("collider_penetration", 1) for v in pomp.values()) < min(kin)
            tol = next((d["config"]["penetration_tolerance"] for d in (t2.get("details") or {}).values()
                        if isinstance(d, dict) and d.get("config")), None)
            out.append("- Table 2, no foot penetration with the dynamic module: foot colliders more than "
                       + ("the tolerance" if tol is None else f"{100 * tol:g} cm")
                       + f" below the surface in {vals} of frames"
                       + (f" (kinematic rows {100 * min(kin):.0f}-{100 * max(kin):.0f} %)" if kin else "")
                       + f": **{'yes' if none else 'no'}**" + (" (fewer than every kinematic row, not none)"
                                                               if fewer and not none else "") + ".")
    t3 = real.get("table3")
    if t3:
        done = [(r["split"], g) for r in t3["runs"] for g in r["summary"]
                if g["content"] == "walk+run" and g["bound"] == 1.0]
        if done:
            ok = all(g["clip_success"] >= 1.0 for _, g in done)
            out.append("- Table 3, 100 % tracking success: " + ", ".join(
                f"{sp} {100 * g['clip_success']:.0f} % / {g['mpjpe_mm']:.1f} mm" for sp, g in done)
                + f": **{'yes' if ok else 'no'}**.")
    f4 = real.get("fig4")
    if f4:
        gaps = {r["variant"]: r.get("gap_40_110") for r in f4.get("runs", []) if r.get("gap_40_110") is not None}
        if f4.get("mean"):                          # several seeds: their mean
            gaps = {v: g["gap_40_110"] for v, g in f4["mean"].items()}
        if "POMP" in gaps and "w/o PEM" in gaps:
            seeds = f4.get("seeds") or []
            out.append(f"- Fig. 4, the phase encoding module narrows the simulated-target velocity gap: "
                       f"{gaps['POMP']:.3f} with it, {gaps['w/o PEM']:.3f} m/s without (frames 40-110"
                       + (f", mean of {len(seeds)} seeds; narrower on {sum(g.get('POMP', {}).get('gap_40_110', 1) < g.get('w/o PEM', {}).get('gap_40_110', 0) for g in f4['per_seed'].values())} of them" if len(seeds) > 1 else "") + "): "
                       f"**{'yes' if gaps['POMP'] < 0.9 * gaps['w/o PEM'] else 'no'}**.")
    f3 = real.get("fig3")
    if f3:
        c = {r["variant"]: r.get("crossed") for r in f3.get("runs", [])}
        if c:
            want = {"w/o DM": True, "w/o PEM": False, "POMP": True}
            same = all(c.get(k) == v for k, v in want.items() if k in c)
            out.append(f"- Fig. 3, w/o PEM stops at the obstacle, POMP crosses it (w/o DM walks through it): "
                       f"**{'yes' if same else 'no'}**.")
    ab = real.get("ablation")
    if ab and "defaults" in ab.get("rows", {}):
        reps = same_setting_repeats(ab, ablation_repeats or [])
        beaten = rows_beating_defaults(ab, reps)
        rows = {k: _with_force(v) for k, v in ab["rows"].items()}
        best = []
        for key, label, fmt, higher in ABLATION_COLUMNS[:4]:
            vals = {k: v["mean"].get(key) for k, v in rows.items() if v["mean"].get(key) is not None}
            if len(vals) > 1:
                best.append(f"{label} {(max if higher else min)(vals, key=vals.get)}")
        out.append(f"- The loop's defaults are the measured best of its choices switched on and off "
                   f"({len(ab.get('seeds', []))} sampler seeds, {1 + len(reps)} training seed(s), {ab.get('split')} "
                   "split): no row beats them, i.e. is better on more of FMD, foot skating, jerk and tracking "
                   "success than it is worse, with the seed ranges apart, in every training seed: "
                   f"**{'yes' if not beaten else 'no, ' + ', '.join(beaten) + ' beat them'}**. The best mean per "
                   "measure (one training seed, margins in the section below): " + "; ".join(best) + ".")
    if not out:
        return []
    return ["## Where this implementation stands", "", "The paper's claims, read off the runs below "
            "(CPU-sized models on Bandai-Namco 2, not the paper's setting):", ""] + out + ["", why_note(real), ""]


def figure_line(r: dict) -> str:
    """The result's figure as a Markdown image (``figure`` the path ``place_figure`` set)."""
    return f"![{Path(r['figure']).stem}]({r['figure']})"


def place_figure(r: dict, json_file: Path) -> None:
    """Point a result's ``figure`` at the PNG of the same name beside its JSON file when there is one (a release's
    figures are written outside the checkout, then copied into experiments/results/ with the JSON): relative to
    docs/ when it lies in the checkout (the page is docs/results.md), else absolute."""
    if not isinstance(r, dict) or not r.get("figure"):
        return
    beside = Path(json_file).resolve().parent / Path(r["figure"]).name
    where = beside if beside.exists() else Path(r["figure"]).resolve()
    inside = where.is_relative_to(REPO.resolve())
    r["figure"] = Path(os.path.relpath(where, REPO.resolve() / "docs")).as_posix() if inside else str(where)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="*", help=f"JSON files (default {RESULTS}/*.json)")
    ap.add_argument("--out", default=str(REPO / "docs" / "results.md"))
    args = ap.parse_args(argv)
    files = [Path(p) for p in args.results] or sorted(RESULTS.glob("*.json"))
    runs = {}
    for f in files:
        r = json.loads(Path(f).read_text())
        place_figure(r, f)
        if isinstance(r, dict) and r.get("experiment") == "table3":      # one file per split
            runs.setdefault("table3", {"experiment": "table3", "runs": []})["runs"].append(r)
        elif isinstance(r, dict) and r.get("experiment") in ELSEWHERE:
            continue
        elif isinstance(r, dict) and "experiment" in r:
            runs[r["experiment"]] = r
    lines = ["# Results", "",
             "Generated by `experiments/make_results.py` from the JSON results of the experiment scripts; rerun "
             "an experiment, then this script, to update it. Each table stands beside the paper's numbers.", "",
             ATTRIBUTION, ""]
    if not runs:
        lines += ["No results yet: run the experiments (see experiments/*.py --help).", ""]
    ablation_repeats = [] if args.results else [json.loads(f.read_text()) for f in sorted(
        (RESULTS / "seeds").glob("ablation_training_seed*.json"))]
    lines += summary(runs, ablation_repeats)
    seed_runs = [] if args.results else [json.loads(f.read_text())            # only with the default results
                                         for f in sorted((RESULTS / "seeds").glob("table1_seed*.json"))]
    spread_file = RESULTS / "spread" / "after.json"
    spread = json.loads(spread_file.read_text()) if spread_file.exists() else None
    for name in ORDER + tuple(sorted(set(runs) - set(ORDER))):
        if name in runs:
            lines += section(runs[name], spread, ablation_repeats)
            if name == "table1":
                lines += seeds_section(runs[name], seed_runs)
            if name == "ablation" and not args.results:
                lines += training_seeds_section(runs[name], ablation_repeats)
    if not args.results and spread is not None:
        lines += spread_section(spread)
    missing = [TITLES[n] for n in REQUIRED if n not in runs]
    if missing:
        lines += ["## Not run yet", ""] + [f"- {m}" for m in missing] + [""]
    text = "\n".join(lines).rstrip() + "\n"
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(f"wrote {args.out} ({len(runs)} results)")
    return text


if __name__ == "__main__":
    main()

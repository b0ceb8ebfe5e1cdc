"""Write docs/results.md from the experiments' JSON results (experiments/results/*.json by default).

Each section shows our table beside the paper's, the command, data, hardware and date of the run, and a
warning banner when the run was a ``--smoke`` run (tiny synthetic data and untrained models) or used small
models. Nothing in docs/results.md is typed by hand except the fixed reading notes below each table.

    .venv/bin/python experiments/make_results.py [JSON ...] [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import PAPER, REPO, RESULTS  # noqa: E402

ATTRIBUTION = (
    "Data: the Bandai-Namco-Research-Motiondataset (CC BY-NC 4.0, (c) 2022 Bandai Namco Research Inc.), the "
    "CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu, funded by NSF EIA-0196217) and DeepMimic's "
    "motion clips (MIT, (c) 2018 Xue Bin Peng), as described in docs/data.md; smoke runs use the project's "
    "procedural synthetic walks (pomp_jax/motion/synthetic.py).")

NOTES = {
    "table1": ("FMD values are only comparable within one encoder (ours is trained by `pomp fmd-encoder` on the "
               "same dataset, 10 epochs, on the body joints only: docs/metrics.md; the paper's encoder is not "
               "published), and foot skating here is in m/s with the MANN weighting of docs/metrics.md (the paper "
               "gives no unit). With `--dynamics` the POMP and POMP-MoE rows run the closed loop with C MuJoCo "
               "between the jitted network stages (`pomp_jax.realtime`), the characters stepped one after another; "
               "PFNN is a kinematic rollout of the whole batch in one jitted call. Runtimes are CPU milliseconds "
               "per frame for the batch, not the paper's RTX 3090 per-character numbers. The models are the "
               "CPU-trained small ones of docs/model.md (10 epochs, 20-25 minutes for POMP and POMP-MoE), all "
               "three trained on the same pairs of the fixed character's replays (docs/physics.md). The replayed "
               "mocap row is `pomp simulate`'s replay of the same clips (the simulator tracking the real motion): "
               "the floor for a simulated row. Two changes to the loop's phase encoding module since the first "
               "tables (docs/phase.md): its window fed the PAE the velocity of Bandai's static `joint_Root` "
               "(carried along with the root in the loop; ~10^5 standard deviations at the PAE's std floor), so "
               "the phase that gates the experts had 40 % of the data's amplitude and the targets jittered (fixed "
               "last version; the same fault the FMD encoder had, docs/metrics.md); and the PEM's phase of one "
               "simulated window changed 0.59-0.63 per frame against the training data's 0.44-0.46 (13 windows "
               "per frame), which stayed in the targets. This version reads it through a phase-locked filter "
               "(`LoopConfig.phase_smoothing` 0.75, chosen on val and checked on train: 0.47-0.48 per frame). "
               "With both, FMD follows the paper: POMP 71 (71-90 over three encoders) < POMP-MoE 87 (87-104) < "
               "PFNN 139 (139-164), POMP ahead on each encoder (last version, the window fixed, no filter: "
               "POMP-MoE 67 < POMP 100; before the fix POMP-MoE fell, FMD 525, and POMP scored 80). Foot "
               "skating: POMP 0.427 and POMP-MoE 0.425 m/s, a tie, both well ahead of PFNN's 0.929 (last "
               "version POMP 0.458 < POMP-MoE 0.487; before the fix POMP 0.865): 2.4x the mocap's 0.175 and "
               "1.2x the replay's 0.365. Tracking success: POMP 15 of 16 (93.8 %, MPJPE 41 mm, root path "
               "error 0.60 m; 87.5 % last version), POMP-MoE 16 of 16 (30 mm, 0.79 m). Styles reproduced: POMP "
               "2/2, POMP-MoE 1/2. A second training seed of both models is below (\"Table 1 over training seeds\"): "
               "POMP ahead on FMD again and on skating too. These are 0.39 M-parameter models trained for 10 CPU "
               "epochs, not the paper's 22 M."),
    "table2": ("Penetration: share of frames with a foot joint more than 1 cm below its standing height over "
               "the terrain; collider penetration: share of frames with one of the simulated character's foot "
               "colliders, dressed on the pose, more than 1 cm below the terrain (corner by corner; the same "
               "measure for every row, docs/metrics.md). The kinematic models were trained on flat-ground data, "
               "so the terrain heights in x are outside their training distribution and their feet go through "
               "the bumps and boxes (the mocap path row: the same clips' own motion laid on the terrain; its "
               "collider penetration 65 % / 7 %). With the dynamic module the simulator keeps most of the feet "
               "on the surface: POMP's colliders are below it in 8.8 % of frames on bumps and 9.6 % on boxes "
               "(1.8 / 2.7 cm deep on average: the soft contacts under the PD's push, and box corners inside the "
               "heightfield's one-cell ramp at a box edge, where `height_at` follows MuJoCo's own triangles; on 60 "
               "sampled penetrating frames of POMP on bumps MuJoCo's own contacts report 1.0 cm of penetration "
               "along the normal on average where the measure reads 1.9 cm vertically at the corner, so the "
               "simulator itself lets the feet sink; stiffer contacts, solref 0.01 s instead of 0.02, on the val "
               "split's bumps: 11.1 -> 8.5 % of frames, not 0, and their mean depth 8.0 -> 23.6 cm, a few deep "
               "outliers), "
               "against 65 / 31 % for PFNN and 86 / 56 % without the dynamic module: far fewer, not the paper's "
               "0 %. With the phase window fixed and the phase filtered (Table 1's note) every POMP character "
               "stays on target on both terrains (tracking success 100 %, MPJPE 46 / 48 mm, no simulator reset; "
               "88 / 81 % without the filter, 56 % on boxes before the window fix, when the mean collider depth "
               "on boxes was 8.2 cm), at about the same collider share (7.4 / 9.4 % without the filter). The "
               "joint measure reads 31-37 % for POMP because the simulated "
               "foot is not the mocap's (the replay of the mocap on flat ground has 31 % by it). Unlike the "
               "paper, POMP without the dynamic module penetrates more than PFNN by either measure; its kinematic "
               "rollout also skates about twice as much as PFNN's (3.3 against 1.9 m/s on bumps, 2.3 against 1.0 on "
               "boxes), so its feet slide through the terrain rather than plant on it, and PFNN's feet float more "
               "(3.8 / 6.4 % of frames against 1.6 / 3.3 %): on terrain a flat-trained model never saw, feet that stay "
               "higher penetrate less (values from the `details` of experiments/results/table2.json)."),
    "fig3": ("Root forward position per variant; the box (0.15 m) appears at frame 40. In this run (CPU-trained "
             "default model) the paper's Fig. 3 outcome: without the dynamic module the kinematic character "
             "walks through the box (65 % of its foot-joint frames inside it after frame 40, 55 % by the foot "
             "colliders), without the phase encoding module the simulated character does not get past it (it "
             "stands with its toes against the box's edge: 61 % of frames with a collider corner more than 1 cm "
             "inside the heightfield's edge ramp), and POMP goes over it (23 % of its frames with a foot "
             "collider more than 1 cm below the surface, at the box edges; 45 % by the foot joints, which read "
             "the simulated foot against the mocap's). The same outcome as in the last two versions (Table 1's "
             "note), with POMP's collider share 14 % without the phase filter and 9.4 % before the phase window "
             "fix. One seed, one box."),
    "fig4": ("Mean |v_sim - v_target| of the root speed (m/s); without the dynamic module the two are equal. "
             "With the phase-locked filter on the phase encoding module (Table 1's note) the gap over frames "
             "40-110, after the box appears, is SMALLER with the module on every seed (0.174 against 0.221, "
             "0.183 against 0.231, 0.199 against 0.205 m/s; 0.185 against 0.219 on average): the paper's "
             "direction. Over all 200 frames it is larger with the module (0.376 against 0.233 on average): "
             "without the module the kinematic module reads its own predicted phase, which is smoother than the "
             "data's (RMS change 0.35 per frame against 0.44-0.46), so its targets barely jitter and the body "
             "tracks them closely on flat ground, while with the module they carry what is left of the phase "
             "noise. Without the filter (last version) the module widened the gap after the box too (0.331 "
             "against 0.219); before the phase window fix (the module fed a static joint's velocity at 10^5 "
             "standard deviations) it was 0.187 against 0.219, not by the paper's mechanism."),
}
NOTES["table3"] = (
    "Tracking of the offline replay (`pomp simulate`: C MuJoCo, the PD of paper eq. (1) with the residual root "
    "force / torque bounded at 1 body weight, retargeted Bandai-2 mocap) on whole clips of each split: MPJPE "
    "(mm, mean over frames and the 21 simulated joints against the mocap, world frame, reset frames included) "
    "and PHC's success (a clip fails if any joint is ever more than 0.5 m off; frames are reset then). Bound 0 "
    "is fully physical: with no balance controller the character falls every 1-2 s. The paper's numbers are "
    "POMP on AMASS in Unity, so only the order of magnitude compares. What the rows depend on is in "
    "docs/physics.md (\"Tracking\").")
TITLES = {"table1": "Table 1: motion quality and cost", "table2": "Table 2: foot penetration on complex terrain",
          "table3": "Table 3: tracking success and MPJPE of the replay",
          "fig3": "Fig. 3: obstacle at frame 40 (DM / PEM ablation)",
          "fig4": "Fig. 4: simulated vs target velocity with and without PEM"}
ORDER = ("table1", "fmd_scale", "table2", "table3", "fig3", "fig4")
REQUIRED = ("table1", "table2", "table3", "fig3", "fig4")      # listed under "Not run yet" when missing
ELSEWHERE = {"controller_study": "docs/physics.md (experiments/controller_study.py --render)"}   # not on this page


def _provenance(r: dict) -> list[str]:
    hw = r.get("hardware", {})
    lines = [f"- command: `{r.get('command', '?')}`", f"- dataset: `{r.get('dataset', '?')}`",
             f"- hardware: {hw.get('cpu', '?')}, {hw.get('cores', '?')} cores, JAX {hw.get('jax', '?')} "
             f"({hw.get('device', '?')}); run {r.get('date', '?')}"]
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


REFERENCE_ROWS = ("mocap", "replayed mocap")     # reference rows, not models: left out of the orderings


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


FMD_SCALE_NOTE = (
    "Each row scores the mocap of Table 1's evaluated clips (16 test clips, 300 frames, the first second masked, "
    "1 s windows every 0.25 s) after one change, with Table 1's encoder (body joints only), against all 344 "
    "windows of the test split's 22 clips; `x identity` divides by the identity row, `floor at same N` is the mean "
    "FMD of random subsets of the identity windows of that size (the bias of the rows with fewer windows), root "
    "speed (mean horizontal) and accel RMS (frame-to-frame change of the joint velocities, per second) are read "
    "from the windows the encoder sees. The generated rows are rerun with `--generated` (same settings as Table "
    "1) and give Table 1's values (PFNN 138.93, POMP 70.62, POMP-MoE 87.26; the loop is deterministic). "
    "Reading: (1) 8.08 is not the FMD of new real motion: 128 of the 149 identity windows are the reference's "
    "own windows; the evaluated clips of the train and val splits, real motion of the same contents, score 61 "
    "and 90. POMP's 71 and POMP-MoE's 87 lie between the two: on this encoder their simulated motion is "
    "about as far from the test split as other real clips are. (2) PFNN's 139 lies where mocap played 1.5x faster (123) or 0.35x slower (193) "
    "lies, and low-passing it brings it to 109 (0.1 s): a part of its distance is its frame-to-frame jitter "
    "(accel RMS 121 against the mocap's 9.7). POMP low-passed: 58-66, POMP-MoE 82-93 (accel RMS 21 and 13 "
    "unfiltered; 27 and 24 without the loop's phase filter, when POMP scored 100 and POMP-MoE 67). (3) Before "
    "the phase encoding module's window was fixed (docs/phase.md) POMP-MoE's "
    "characters spent the run on the ground (root speed 0.68 m/s, FMD 525, with a single content scored "
    "against the whole split: run clips only 508) and POMP scored 80. (4) The encoder is now insensitive to what does "
    "not look like motion change: i.i.d. jitter of 1 mm scores 8.1, of 1 cm 14; it separates time reversal "
    "(476), the pose without its root path (334), a sliding statue (40), mirroring (68). (5) Input blocks: with "
    "the velocities replaced by the encoder's training mean the mocap scores 64, with the positions replaced "
    "265, so the embedding follows the root-frame pose most. Before the encoder left out Bandai's static "
    "`joint_Root` (docs/metrics.md), every generated row sat at 654-790 on this scale, next to one content "
    "scored against the split, whatever the model.")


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
    out += [FMD_SCALE_NOTE, ""]
    if r.get("figure"):
        out += [f"Figure: `{r['figure']}`", ""]
    return out + _provenance(r) + [""]


SEEDS_NOTE = (
    "Each model above is one training run. This table reruns Table 1 (same command, same encoders and clips) "
    "with POMP and POMP-MoE retrained by the shipped model's command with another `--seed` (10 epochs each, "
    "`docs/model.md`; validation MSE 0.1588 and 0.1774 against seed 0's 0.1578 and 0.179); seed 0 is the table "
    "above. The loop and its choices are the same for every row. Reading: POMP's FMD is below POMP-MoE's on "
    "both seeds (70.6 against 87.3, 92.0 against 106.5) and on each of the three encoders in both runs; foot "
    "skating is a tie on seed 0 (0.427 against 0.425) and POMP's on seed 1 (0.372 against 0.452), so over the "
    "two seeds POMP leads on both measures (means 81 / 0.399 against 97 / 0.439). The spread between two seeds "
    "of one model (about 20 in FMD) is as large as the gap between the models (15-17), so two seeds show a "
    "consistent direction, not a settled margin. The closed loop also amplifies float rounding: in a one-off "
    "rerun of Table 1 with a mathematically identical reordering of the loop's phase arithmetic (the shift "
    "wrapped before cos / sin; not shipped) POMP's skating read 0.440 instead of 0.427 and its FMD 70.5 "
    "instead of 70.6, POMP-MoE's 0.425 / 87.2, PFNN's 0.903 / 140.9: differences of that size are noise.")


WRENCH_NOTE = ("External wrench on the root (`sim/wrench.py`): every force on the free joint that is neither a "
               "contact nor gravity (today the residual root force / torque), per physics step; |F| / (m g) and "
               "|tau| / (m g x 1 m), mean and share of steps above 5 %, outside the user's pushes (the push windows "
               "apart). \"none\": a row without a simulator.")


def wrench_cells(ew) -> dict:
    """Table cells of an ``external_wrench`` summary (``sim.wrench.external_wrench_summary``); None: a row
    without a simulator."""
    keys = ("ext. F/mg", "ext. tau/mg·m", "ext. > 5 % (steps)", "ext. > 5 % in push")
    if ew is None:
        return dict.fromkeys(keys, "none")
    o, p = ew["outside_push"], ew["push"]
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"  # noqa: E731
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
    rows = {}
    for r in [table1] + seed_runs:
        for model, d in r.get("details", {}).items():
            if model == "pfnn" or not isinstance(d, dict) or "fmd" not in d:
                continue
            seed = d.get("training_seed")
            name = {"pomp": "POMP", "pomp-moe": "POMP-MoE"}.get(model, model)
            rows[f"{name}, training seed {'?' if seed is None else seed}"] = {
                "FMD": round(d["fmd"], 1), "foot skating (m/s)": round(d["foot_skating"], 3),
                "success": f"{100 * d['success_rate']:.1f} %" if d.get("success_rate") is not None else "-",
                "MPJPE (mm)": round(d["mpjpe_mm"], 1) if d.get("mpjpe_mm") is not None else "-",
                "root path error (m)": round(d["root_path_error_m"], 2),
                **(wrench_cells(d["external_wrench"]) if "external_wrench" in d else {})}
    for model in sorted({k.split(",")[0] for k in rows}):
        mine = [v for k, v in rows.items() if k.split(",")[0] == model]
        if len(mine) > 1:
            rows[f"{model}, mean of {len(mine)} seeds"] = {
                "FMD": round(sum(v["FMD"] for v in mine) / len(mine), 1),
                "foot skating (m/s)": round(sum(v["foot skating (m/s)"] for v in mine) / len(mine), 3),
                "success": "-", "MPJPE (mm)": "-",
                "root path error (m)": round(sum(v["root path error (m)"] for v in mine) / len(mine), 2)}
    rows = dict(sorted(rows.items(), key=lambda kv: kv[0].split(",")[0]))
    out = ["### Table 1 over training seeds", "", SEEDS_NOTE, "",
           markdown_table(rows, row_header="model, seed").rstrip(), ""]
    for x in seed_runs:
        out += [f"- `{x['command']}`" + (f" ({x['date']})" if x.get("date") else "")]
    return out + [""]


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
    out += ["Paper (AMASS):", "", markdown_table(paper, row_header="Paper").rstrip(), "", NOTES["table3"], ""]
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
    lines += ["", f"- command: `{after.get('command')}` ({after.get('date')}); each seed is a `pomp eval ... --split "
              "val --characters 8 --frames 300 --dynamics --seed S` (the `command` of its JSON, listed under "
              "`sources`); the dataset is `pomp prepare` of the default model's 289 source clips (docs/usage.md, "
              "\"The default model\"), then `pomp simulate DATASET --split val` and `pomp fmd-encoder DATASET "
              "DATASET/models/fmd_encoder.npz --epochs 10`", ""]
    return lines


def section(r: dict) -> list[str]:
    from pomp_jax.eval.report import markdown_table

    name = r["experiment"]
    if name == "fmd_scale":
        return fmd_scale_section(r)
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
            out += [f"Figure: `{r['figure']}`", ""]
    out += [NOTES.get(name, ""), ""] + _provenance(r) + [""]
    return out


WHY = (
    "Why, as far as this project has measured: the models are the small CPU-trained ones (0.12-0.39 M "
    "parameters, 10 epochs in 20-25 minutes, docs/model.md) against the paper's 22 M trained on a GPU; "
    "the training data is flat ground only (every Bandai clip fits the flat terrain patch), so on bumps and "
    "boxes the kinematic module sees terrain inputs it never learnt, and the simulator's soft contacts let "
    "the feet sink about 1 cm under load; the kinematic module was trained on the phase of the mocap's own "
    "windows and in the loop gets the phase of one simulated window, noisier even through the loop's "
    "phase-locked filter (targets' foot second difference 2.1 cm/frame^2 on val against the mocap's 0.9); and "
    "POMP and POMP-MoE are one training run each. Three faults were found and fixed, and every table above is "
    "after all of them: the FMD encoder and the phase encoding module's window both read Bandai's static "
    "`joint_Root` (docs/metrics.md, docs/phase.md), and the closed loop's simulator floor was 5.1 cm higher "
    "than the replay's (docs/physics.md). The loop's choices (window fade, phase filter) were made on the val "
    "and train splits; no number here was tuned on the test split.")


def summary(runs: dict) -> list[str]:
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
            out.append(f"- Table 2, no foot penetration with the dynamic module: foot colliders more than 1 cm "
                       f"below the surface in {vals} of frames"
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
    if not out:
        return []
    return ["## Where this implementation stands", "", "The paper's claims, read off the runs below "
            "(CPU-sized models on Bandai-Namco 2, not the paper's setting):", ""] + out + ["", WHY, ""]


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="*", help=f"JSON files (default {RESULTS}/*.json)")
    ap.add_argument("--out", default=str(REPO / "docs" / "results.md"))
    args = ap.parse_args(argv)
    files = [Path(p) for p in args.results] or sorted(RESULTS.glob("*.json"))
    runs = {}
    for f in files:
        r = json.loads(Path(f).read_text())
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
    lines += summary(runs)
    seed_runs = [] if args.results else [json.loads(f.read_text())            # only with the default results
                                         for f in sorted((RESULTS / "seeds").glob("table1_seed*.json"))]
    for name in ORDER + tuple(sorted(set(runs) - set(ORDER))):
        if name in runs:
            lines += section(runs[name])
            if name == "table1":
                lines += seeds_section(runs[name], seed_runs)
    spread = RESULTS / "spread" / "after.json"
    if not args.results and spread.exists():
        lines += spread_section(json.loads(spread.read_text()))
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

"""The reading notes of docs/results.md (used by make_results.py): each note is a function of its experiment's JSON,
and every number in it is read from that JSON (nothing measured is typed here)."""

from __future__ import annotations

from pomp_jax.eval.metrics import SUCCESS_THRESHOLD

REFERENCE_ROWS = ("mocap", "replayed mocap")     # reference rows, not models: left out of the orderings
KEYS = {"PFNN": "pfnn", "POMP-MoE": "pomp-moe", "POMP": "pomp"}


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _models(r: dict) -> dict:
    return {k: v for k, v in r.get("rows", {}).items() if not k.startswith(REFERENCE_ROWS)}


def _ref(r: dict, prefix: str) -> dict | None:
    return next((v for k, v in r.get("rows", {}).items() if k.startswith(prefix)), None)


def setting_note(r: dict) -> str:
    """What the JSON says about the rollout setting of its rows (issue 24)."""
    if r.get("rollout_setting"):
        parts = []
        for row, s in r["rollout_setting"].items():
            if isinstance(s, dict):
                parts.append(f"{row}: inputs clipped at {s.get('input_clip')} std, impulses {s.get('impulses_fed')} "
                             f"(trained on {s.get('impulses_trained')}), {s.get('phase_fed')} fed back")
        return "Rollout setting (`rollout_setting` of the JSON): " + "; ".join(parts) + "."
    return ("This JSON predates the recorded rollout setting (issue 24): its kinematic-only rows were fed zero "
            "impulses and PFNN's inputs were not clipped; the section \"Kinematic-only rows: the impulse inputs\" "
            "measures what that does on the val split.")


def table1_note(r: dict) -> str:
    rows, det = _models(r), r.get("details", {})
    mocap, replay = _ref(r, "mocap"), _ref(r, "replayed mocap")
    out = ["FMD values are only comparable within one encoder (ours is trained by `pomp fmd-encoder` on the same "
           "dataset, on the body joints only: docs/metrics.md; the paper's encoder is not published), and foot "
           "skating here is in m/s with the MANN weighting of docs/metrics.md (the paper gives no unit)."]
    if r.get("dynamics"):
        out.append("With `--dynamics` the POMP and POMP-MoE rows run the closed loop with C MuJoCo between the jitted "
                   "network stages (`pomp_jax.realtime`), the characters stepped one after another; PFNN is a "
                   "kinematic rollout of the whole batch in one jitted call.")
    out.append("Runtimes are CPU milliseconds per frame for the batch, not the paper's RTX 3090 per-character "
               "numbers. The replayed mocap row is `pomp simulate`'s replay of the same clips (the simulator "
               "tracking the real motion): the floor for a simulated row.")
    per = {k: v.get("fmd_per_encoder") for k, v in rows.items() if v.get("fmd_per_encoder")}
    if "POMP" in per and len(per) > 1:
        n = len(per["POMP"])
        ahead = sum(all(per["POMP"][i] < per[k][i] for k in per if k != "POMP") for i in range(n))
        out.append(f"POMP has the lowest FMD on {ahead} of the {n} encoders.")
    sk = rows.get("POMP", {}).get("foot_skating")
    if sk is not None and mocap and replay:
        out.append(f"POMP's foot skating is {sk / mocap['foot_skating']:.1f}x the mocap's and "
                   f"{sk / replay['foot_skating']:.1f}x the replay's.")
    track = []
    for name, key in KEYS.items():
        d = det.get(key) or {}
        if d.get("success_rate") is not None:
            track.append(f"{name} {round(d['success_rate'] * d['clips'])} of {d['clips']} clips "
                         f"({pct(d['success_rate'])}, MPJPE {d['mpjpe_mm']:.0f} mm, root path error "
                         f"{d['root_path_error_m']:.2f} m)")
    if track:
        out.append("Tracking success: " + "; ".join(track) + ".")
    styles = {k: v["styles"] for k, v in rows.items() if v.get("styles")}
    if styles:
        out.append("Styles reproduced: " + ", ".join(f"{k} {v}" for k, v in styles.items()) + ".")
    sizes = sorted(d["n_params"] for d in det.values() if isinstance(d, dict) and d.get("n_params"))
    if sizes:
        out.append(f"These are {sizes[0] / 1e6:.2f}-{sizes[-1] / 1e6:.2f} M-parameter models (docs/model.md), not "
                   "the paper's.")
    return " ".join(out + [setting_note(r)])


def table2_note(r: dict) -> str:
    det = r.get("details", {})
    tol = next((d["config"]["penetration_tolerance"] for d in det.values() if isinstance(d, dict) and
                d.get("config")), None)
    cm = "the tolerance" if tol is None else f"{100 * tol:g} cm"
    out = [f"Penetration: share of frames with a foot joint more than {cm} below its standing height over the "
           f"terrain; collider penetration: share of frames with one of the simulated character's foot colliders, "
           f"dressed on the pose, more than {cm} below the terrain (corner by corner; the same measure for every "
           "row, docs/metrics.md). The kinematic models were trained on flat-ground data, so the terrain heights "
           "in x are outside their training distribution (the mocap path row: the same clips' own motion laid on "
           "the terrain)."]
    for kind, t in (r.get("per_terrain") or {}).items():
        pomp = t.get("POMP")
        kin = {k: v for k, v in t.items() if k != "POMP" and not k.startswith("mocap")}
        parts = []
        if pomp:
            d = det.get(f"{kind}/POMP", {})
            parts.append(f"POMP's colliders are below it in {pct(pomp.get('collider_penetration'))} of frames "
                         f"({100 * (pomp.get('collider_penetration_mean_depth_m') or 0):.1f} cm deep on average; "
                         f"tracking success {pct(d.get('success_rate'))}, MPJPE {d.get('mpjpe_mm', 0):.0f} mm, "
                         f"{pomp.get('resets', 0)} resets)")
        parts += [f"{k} {pct(v.get('collider_penetration'))} (foot skating {v['foot_skating']:.2f} m/s, floating "
                  f"{pct(det.get(f'{kind}/{k}', {}).get('floating'))})" for k, v in kin.items()]
        if parts:
            out.append(f"On {kind}: " + "; ".join(parts) + ".")
    more = {kind: t["POMP w/o DM"]["collider_penetration"] > t["PFNN"]["collider_penetration"]
            for kind, t in (r.get("per_terrain") or {}).items() if "POMP w/o DM" in t and "PFNN" in t}
    for verdict in (True, False):
        kinds = [k for k, v in more.items() if v == verdict]
        if kinds:
            out.append(f"On {' and '.join(kinds)} POMP without the dynamic module penetrates "
                       f"{'more' if verdict else 'less'} than PFNN by the collider measure"
                       + (" (unlike the paper)." if verdict else "."))
    return " ".join(out + [setting_note(r)])


def table3_note(runs: list[dict]) -> str:
    bounds = sorted({g["bound"] for r in runs for g in r["summary"]})
    zero = [(r["split"], g) for r in runs for g in r["summary"] if g["bound"] == 0 and g["content"] == "walk+run"]
    out = ["Tracking of the offline replay (`pomp simulate`: C MuJoCo, the PD of paper eq. (1) with the residual "
           f"root force / torque bounded at {' or '.join(f'{b:g}' for b in bounds)} body weights, retargeted "
           "Bandai-2 mocap) on whole clips of each split: MPJPE (mm, mean over frames and the simulated joints "
           "against the mocap, world frame, reset frames included) and PHC's success (a clip fails if any joint is "
           f"ever more than {SUCCESS_THRESHOLD:g} m off; frames are reset then)."]
    if zero:
        out.append("Bound 0 is fully physical (no balance controller): clip success "
                   + ", ".join(f"{sp} {pct(g['clip_success'])}" for sp, g in zero) + " on walk+run.")
    out.append("The paper's numbers are POMP on AMASS in Unity, so only the order of magnitude compares. What the "
               "rows depend on is in docs/physics.md (\"Tracking\").")
    return " ".join(out)


def fig3_note(r: dict) -> str:
    runs = {x["variant"]: x for x in r.get("runs", []) if "skipped" not in x}
    first = next(iter(runs.values()), {})
    box, at = first.get("box_height"), first.get("obstacle_frame")
    out = ["Root forward position per variant; the box" + (f" ({box:g} m)" if box else "")
           + f" appears at frame {at}."]
    for v, x in runs.items():
        out.append(f"{v}: {'crosses' if x['crossed'] else 'does not cross'} the box; after frame {at} "
                   f"{pct(x['penetration_after_40'])} of its foot-joint frames and "
                   f"{pct(x['collider_penetration_after_40'])} by the foot colliders are inside the terrain.")
    out.append("One seed, one box." + (" " + setting_note({"rollout_setting": {v: x.get("rollout_setting")
                                                                                for v, x in runs.items()}})
                                        if all(x.get("rollout_setting") for x in runs.values()) else ""))
    return " ".join(out)


def fig4_note(r: dict) -> str:
    out = ["Mean |v_sim - v_target| of the root speed (m/s); without the dynamic module the two are equal."]
    per, mean = r.get("per_seed") or {}, r.get("mean") or {}
    if "POMP" in mean and "w/o PEM" in mean:
        narrower = [s for s, g in per.items() if g["POMP"]["gap_40_110"] < g["w/o PEM"]["gap_40_110"]]
        window = "-".join(k for k in "gap_40_110".split("_")[1:])
        out.append(f"Over frames {window}, after the box appears, the gap with the phase encoding module is "
                   f"{mean['POMP']['gap_40_110']:.3f} against {mean['w/o PEM']['gap_40_110']:.3f} without it on "
                   f"average, smaller on {len(narrower)} of {len(per)} seeds; over all frames "
                   f"{mean['POMP']['gap_all']:.3f} against {mean['w/o PEM']['gap_all']:.3f}.")
        if mean["POMP"]["gap_all"] > mean["w/o PEM"]["gap_all"]:
            out.append("Over all frames the module widens it: without it the kinematic module reads its own "
                       "predicted phase, smoother than the data's, so its targets barely jitter on flat ground.")
    return " ".join(out)


def fmd_scale_note(r: dict) -> str:
    rows = r.get("rows", {})
    f = lambda k: rows.get(k, {}).get("fmd")  # noqa: E731
    acc = lambda k: rows.get(k, {}).get("accel_rms")  # noqa: E731
    ident = "identity (Table 1 mocap row)"
    out = ["Each row scores the mocap of Table 1's evaluated clips after one change, with Table 1's encoder "
           "(body joints only), against all windows of the split; `x identity` divides by the identity row, "
           "`floor at same N` is the mean FMD of random subsets of the identity windows of that size, root speed "
           "(mean horizontal) and accel RMS (frame-to-frame change of the joint velocities, per second) are read "
           "from the windows the encoder sees."]
    if f(ident) is not None:
        n_in, n = r.get("identity_windows_in_reference"), rows[ident].get("windows")
        out.append(f"(1) The identity row's {f(ident):.2f} is not the FMD of new real motion"
                   + (f": {n_in} of its {n} windows are the reference's own windows" if n_in is not None else "")
                   + "; other real clips of the same contents score "
                   + ", ".join(f"{f(k):.0f} ({k.replace(' (real, other clips)', '')})" for k in rows
                               if "(real, other clips)" in k) + ".")
    gen = r.get("generated") or {}
    if "PFNN" in gen and f("generated pfnn, low-pass 0.1 s") is not None:
        out.append(f"(2) PFNN's {gen['PFNN']:.0f} falls to {f('generated pfnn, low-pass 0.1 s'):.0f} low-passed "
                   f"(0.1 s): part of its distance is frame-to-frame jitter (accel RMS "
                   f"{acc('generated pfnn'):.0f} against the mocap's {acc(ident):.1f}).")
    noise = [k for k in ("jitter 0.1 cm", "jitter 1 cm", "time-reversed", "in place (root path removed)",
                         "sliding statue (mean pose on the root path)", "mirrored") if f(k) is not None]
    if noise:
        out.append("(3) What the encoder separates: " + ", ".join(f"{k} {f(k):.1f}" for k in noise) + ".")
    inputs = [k for k in rows if k.startswith("input:")]
    if inputs:
        out.append("(4) Input blocks: " + ", ".join(f"{k[len('input: '):]} {f(k):.0f}" for k in inputs) + ".")
    return " ".join(out)


def seeds_note(rows: dict) -> str:
    """Reading of the seeds table (``rows``: "MODEL, training seed S" -> cells)."""
    per: dict[str, dict[str, dict]] = {}
    for k, v in rows.items():
        model, _, rest = k.partition(", ")
        if rest.startswith("training seed"):
            per.setdefault(model, {})[rest.split()[-1]] = v
    out = ["Each model in Table 1 is one training run. This table reruns Table 1 (same command, encoders and "
           "clips) with its models retrained with another `--seed`; the loop and its choices are the same "
           "for every row."]
    a, b = per.get("POMP", {}), per.get("POMP-MoE", {})
    common = sorted(set(a) & set(b))
    if common:
        fmd = "; ".join(f"seed {s}: {a[s]['FMD']} against {b[s]['FMD']}" for s in common)
        sk = "; ".join(f"seed {s}: {a[s]['foot skating (m/s)']} against {b[s]['foot skating (m/s)']}" for s in common)
        out.append(f"POMP against POMP-MoE, FMD {fmd}; foot skating {sk}.")
        if len(common) > 1:
            spread = max(abs(a[s]["FMD"] - a[t]["FMD"]) for s in common for t in common)
            gaps = [abs(a[s]["FMD"] - b[s]["FMD"]) for s in common]
            out.append(f"POMP's FMD moves by {spread:.1f} between seeds; the gap between the models is "
                       f"{min(gaps):.1f}-{max(gaps):.1f}: " + ("a direction, not a settled margin."
                                                              if spread >= min(gaps) else "beyond the seed spread."))
    return " ".join(out)


def why_note(runs: dict) -> str:
    t1 = runs.get("table1") or {}
    sizes = sorted(d["n_params"] for d in (t1.get("details") or {}).values() if isinstance(d, dict)
                   and d.get("n_params"))
    size = f" ({sizes[0] / 1e6:.2f}-{sizes[-1] / 1e6:.2f} M parameters)" if sizes else ""
    return (f"Why, as far as this project has measured: the models are the small CPU-trained ones{size}, docs/model.md, "
            "against the paper's trained on a GPU; the training data is flat ground only, so on bumps and boxes "
            "the kinematic module sees terrain inputs it never learnt, and the simulator's soft contacts let the "
            "feet sink under load; the kinematic module was trained on the phase of the mocap's own windows and in "
            "the loop gets the phase of one simulated window; and POMP and POMP-MoE are few training runs each. "
            "The loop's choices (window fade, phase filter, input clip) were made on the val and train splits and "
            "are measured on and off in \"The loop's departures from the paper\"; no number here was tuned on the "
            "test split.")


NOTES = {"table1": table1_note, "table2": table2_note, "fig3": fig3_note, "fig4": fig4_note}

__all__ = ["NOTES", "REFERENCE_ROWS", "pct", "setting_note", "table1_note", "table2_note", "table3_note", "fig3_note",
           "fig4_note", "fmd_scale_note", "seeds_note", "why_note"]

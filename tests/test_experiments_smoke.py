"""The experiments' --smoke modes (tiny synthetic dataset, tiny untrained models; kinematic only, so no MJX
compile) and experiments/make_results.py on their JSON. One work folder per test process (module fixtures), so
the dataset, the checkpoints and the compiled rollouts are shared by this module's tests; a test that reads
Table 1's JSON asks for the ``tables`` fixture that writes it, so the tests pass alone and in any order."""

from __future__ import annotations

import importlib
import json
import re
import sys
from pathlib import Path

import pytest

from conftest import persistent_xla_cache  # noqa: E402

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


@pytest.fixture(scope="module", autouse=True)
def compile_cache(tmp_path_factory):
    """A persistent XLA cache for this module's repeated compiles (its own folder: no test reads another's files)."""
    with persistent_xla_cache(tmp_path_factory.mktemp("xla-cache")):
        yield


def _script(name: str):
    if str(EXPERIMENTS) not in sys.path:
        sys.path.insert(0, str(EXPERIMENTS))
    return importlib.import_module(name)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("expsmoke")


@pytest.fixture(scope="module")
def tables(work):
    """Tables 1 and 2 in --smoke mode, written into ``work`` (table1.json, table2.json)."""
    # the smoke encoder twice: the mean over "both encoders" must be the one encoder's FMD
    t1 = _script("table1_quality").main(["--smoke", "--work", str(work), "--models", "pfnn,pomp",
                                         "--more-fmd-encoders", str(work / "models" / "fmd_encoder.npz")])
    t2 = _script("table2_penetration").main(["--smoke", "--work", str(work), "--models", "pfnn"])
    return t1, t2


def test_table1_and_table2_smoke(tables, work):
    t1, t2 = tables
    saved = json.loads((work / "table1.json").read_text())
    assert saved["smoke"] is True and set(saved["rows"]) == {"PFNN", "POMP", "mocap (same clips)"}
    for m in ("PFNN", "POMP"):
        row = t1["rows"][m]
        assert row["fmd"] >= 0 and row["foot_skating"] >= 0 and row["runtime_ms"] > 0 and row["styles"].endswith("/2")
        assert row["fmd_mean"] == pytest.approx(row["fmd"], rel=1e-5) and len(row["fmd_per_encoder"]) == 2
    assert saved["details"]["pomp"]["n_params"] > 0 and "--smoke" in saved["command"]
    assert (work / "table1.png").stat().st_size > 0 and "| PFNN |" in saved["table"]
    # one rollout setting for every row, the models' hashes and the code, written by the code
    assert set(saved["rollout_setting"]) == {"PFNN", "POMP"} and saved["release"]["release"] is None
    for m in ("PFNN", "POMP"):
        rs = saved["rollout_setting"][m]
        assert rs["input_conditioning"] == "loop.condition_inputs" and rs["input_clip"] == 2.0
        assert len(saved["model_files"][m]["kinematic"]["sha256"]) == 64 and saved["rows"][m]["jerk"] > 0
    assert saved["rows"]["mocap (same clips)"]["jerk"] > 0 and len(saved["code"]["commit"]) == 40

    assert t2["terrains"] == ["bumps"] and "PFNN (bumps)" in t2["rows"] and "POMP (bumps)" not in t2["rows"]
    assert t2["rollout_setting"]["bumps/PFNN"]["impulses_fed"] == "masked"
    assert 0.0 <= t2["rows"]["PFNN (bumps)"]["penetration"] <= 1.0 and (work / "table2.png").exists()


def test_fig3_fig4_and_results_page(tables, work):
    f3 = _script("fig3_ablation").main(["--smoke", "--work", str(work)])
    (run,) = f3["runs"]
    assert run["variant"] == "w/o DM" and run["frames"] == 80 and len(run["root_z"]) == 80
    assert run["obstacle_frame"] == 40 and run["resets"] == 0 and 0 <= run["penetration_after_40"] <= 1
    f4 = _script("fig4_pem_velocity").main(["--smoke", "--work", str(work), "--seeds", "0", "1"])
    (r4,) = f4["runs"]
    assert r4["gap_all"] == 0.0            # kinematic only: the simulated pose is the target pose
    assert f4["seeds"] == [0, 1] and set(f4["per_seed"]) == {"0", "1"} and f4["mean"]["w/o DM"]["gap_all"] == 0.0

    t3 = _script("table3_tracking").main(["--smoke", "--work", str(work / "t3"), "--split", "test", "--all-of",
                                          "walk", "--per-content", "0", "--bounds", "1",
                                          "--out", str(work / "table3.json")])
    assert t3["experiment"] == "table3" and t3["smoke"]
    assert t3["release"]["split"] == "test" and t3["release"]["release"] is None      # smoke: allowed
    assert run["rollout_setting"]["dynamics"] is False and run["model_files"]["kinematic"]["sha256"]
    files = [str(work / f"{n}.json") for n in ("table1", "table2", "table3", "fig3", "fig4")]
    text = _script("make_results").main(files + ["--out", str(work / "results.md")])
    assert "Over seeds 0, 1" in text
    assert text.count("**SMOKE RUN**") == 5 and "| PFNN | 10.25 |" in text and "Measured ordering" in text and "Bandai-Namco" in text
    assert "table1_quality.py --smoke" in text and "Not run yet" not in text
    assert "| test, walk, bound 1 |" in text
    # the smoke clip's replay MPJPE at bound 1 (29.8 mm when written); 3 mm of slack for float reordering
    row = re.search(r"\| POMP test \| 100 % \| ([0-9.]+) \|", text)
    assert row and abs(float(row.group(1)) - 29.8) <= 3.0, row


def test_closed_loop_push_smoke_and_grading(tmp_path):
    """``experiments/closed_loop_push.py --smoke``: two pushed demo runs of a tiny model; each row says whether it fell
    after the push and how far the joints are from the target; the grading counts falls per controller and
    impulse."""
    mod = _script("closed_loop_push")
    res = mod.main(["--smoke", "--workers", "1", "--out", str(tmp_path / "push.json")])
    assert res["smoke"] and [r["impulse_ns"] for r in res["rows"]] == [0.0, 30.0]
    for r in res["rows"]:
        assert r["controller"] == "pd" and r["gap_end_m"] >= 0.0 and r["gap_peak_after_push_m"] >= r["gap_end_m"] - 1e-9
    assert set(res["summary"]["pd"]) == {"0", "30"} and res["summary"]["pd"]["30"]["runs"] == 1
    g = mod.grade([{"controller": "mpc", "impulse_ns": 60.0, "fell_after_push": f, "gap_end_m": 0.1} for f in
                   (True, False, False, True)])
    assert g["mpc"]["60"] == {"runs": 4, "fell": 2, "fell_share": 0.5, "gap_end_m_mean": 0.1}


def test_loop_options_smoke_and_variant_parsing():
    mod = _script("loop_options")
    assert mod.parse_variant("tracked:0.2,clip=2.5") == ({"anchor": "tracked", "anchor_gain": 0.2, "input_clip": 2.5},
                                                          False)
    assert mod.parse_variant("kinematic-only") == ({}, True)
    assert mod.parse_variant("kinematic-only,clip=3") == ({"input_clip": 3.0}, True)
    from pomp_jax.errors import PompInputError

    for bad in ("simulated,clap=2", "tracked:x", ""):
        with pytest.raises(PompInputError, match="variant"):
            mod.parse_variant(bad)
    res = mod.main(["--smoke"])
    assert res["smoke"] and len(res["rows"]) == 1
    row = res["rows"][0]
    assert 0.0 <= row["progress_m"] <= row["path_length_m"] and row["cross_track_mean_m"] >= 0.0


def test_compare_replays_reads_two_simulate_records(tmp_path):
    mod = _script("compare_replays")
    from pomp_jax.errors import DatasetError

    clips = {"a": {"split": "val", "labels": {"content": "run"}}, "b": {"split": "val", "labels": {"content": "run"}},
             "c": {"split": "train", "labels": {"content": "walk"}}}
    for name, rec in (("old", {"a": (50.0, 1, 100), "b": (20.0, 0, 300), "c": (30.0, 0, 10)}),
                      ("new", {"a": (40.0, 0, 100), "b": (20.0, 2, 300)})):
        (tmp_path / name).mkdir()
        st = {"simulate": {"clips": {k: {"mpjpe_mm": m, "failures": f, "frames": n} for k, (m, f, n) in rec.items()}}}
        (tmp_path / name / "manifest.json").write_text(json.dumps({"clips": clips, "stages": st}))
    rows = mod.main([str(tmp_path / "old"), str(tmp_path / "new")])
    assert [(r["split"], r["content"]) for r in rows] == [("val", "run"), ("val", "all")]   # c: not in the new record
    assert {k: v for k, v in rows[1].items() if k != "content"} == {k: v for k, v in rows[0].items() if k != "content"}
    r = rows[0]
    assert (r["split"], r["content"], r["clips"], r["frames"]) == ("val", "run", 2, 400)
    assert r["old_mpjpe_mm"] == pytest.approx((50 * 100 + 20 * 300) / 400)
    assert r["new_mpjpe_mm"] == pytest.approx((40 * 100 + 20 * 300) / 400)
    assert (r["old_clip_success"], r["new_clip_success"], r["old_reset_frames"], r["new_reset_frames"]) == (0.5, 0.5, 1, 2)
    # a replay under way keeps another config's records until it redoes their clips: those are not compared
    (tmp_path / "mixed").mkdir()
    st = {"simulate": {"hash": "h", "clips": {"a": {"mpjpe_mm": 40.0, "failures": 0, "frames": 100, "hash": "h"},
                                             "b": {"mpjpe_mm": 20.0, "failures": 0, "frames": 300, "hash": "x"}}}}
    (tmp_path / "mixed" / "manifest.json").write_text(json.dumps({"clips": clips, "stages": st}))
    assert [r["clips"] for r in mod.compare(tmp_path / "old", tmp_path / "mixed")] == [1, 1]
    assert mod.compare(tmp_path / "old", tmp_path / "mixed", ("train",)) == []
    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "manifest.json").write_text(json.dumps({"clips": {}, "stages": {}}))
    with pytest.raises(DatasetError, match="simulate stage"):
        mod.compare(tmp_path / "bare", tmp_path / "new")


def test_fmd_scale_smoke(tables, work):
    """experiments/fmd_scale.py on the smoke data: identity is Table 1's mocap row (table1 --smoke in this work
    folder), degradations score above it, and the JSON / plot are written."""
    mod = _script("fmd_scale")
    res = mod.main(["--smoke", "--work", str(work)])
    rows = res["rows"]
    ident = rows["identity (Table 1 mocap row)"]
    assert ident["windows"] >= 2 and ident["fmd"] is not None and ident["x_floor"] == 1.0
    for name in ("speed 0.5x", "jitter 3 cm", "sliding statue (mean pose on the root path)",
                 "in place (root path removed)", "time-reversed"):
        assert rows[name]["fmd"] > ident["fmd"], name
    assert rows["speed 0.5x"]["windows"] >= ident["windows"]         # slower playback: the clip lasts longer
    assert res["identity_check"]["matches"], res["identity_check"]
    saved = json.loads((work / "fmd_scale.json").read_text())
    assert saved["smoke"] and "| identity (Table 1 mocap row) |" in saved["table"]
    assert (work / "fmd_scale.png").stat().st_size > 0
    import numpy as np

    clips = np.random.default_rng(0).normal(size=(2, 40, 3, 3))      # a batch filters along frames, per clip
    np.testing.assert_allclose(mod.low_pass(clips, 0.1, 30.0), np.stack([mod.low_pass(c, 0.1, 30.0) for c in clips]))
    assert len(mod.time_stretch(clips[0], 0.5)) == 79
    text = _script("make_results").main([str(work / "fmd_scale.json"), "--out", str(work / "results_fmd.md")])
    assert "### Reading Table 1's FMD" in text and "| identity (Table 1 mocap row) |" in text


def test_controller_study_smoke(tmp_path):
    """experiments/controller_study.py --smoke: one synthetic walk, PD (built and refitted feet), ID-NNLS, MJID,
    SIMBICON and the sampling MPC (a tiny setting) at root bounds 1 and 0. At bound 0 nothing but contacts and
    gravity acts on the root (exactly 0 external wrench in every physics step); at bound 1 the assist is used and
    the PD tracks the walk without a reset; the docs block renders from the JSON."""
    mod = _script("controller_study")
    out = tmp_path / "controller_study.json"
    res = mod.main(["--smoke", "--work", str(tmp_path), "--frames", "40", "--bounds", "1", "0", "--fit-feet",
                    "--also-shipped", "pd", "--json", str(out), "--no-progress"])
    saved = json.loads(out.read_text())
    assert saved["smoke"] and "--smoke" in saved["command"] and saved["code"]
    summ = {(s["controller"], s["feet"], s["bound"]): s for s in saved["summary"]}
    assert set(summ) == {(c, f, b) for c, f in (("pd", "refit"), ("id-nnls", "refit"), ("mjid", "refit"),
                                                 ("simbicon", "refit"), ("mpc", "refit"), ("pd", "shipped")) for b in (1.0, 0.0)}
    for (c, f, b), s in summ.items():
        w = s["external_wrench"]["outside_push"]
        assert w["steps"] == 39 * res["substeps"]
        if b == 0.0:
            assert w["force_mean"] == 0.0 and w["torque_mean"] == 0.0 and w["share_above"] == 0.0, (c, f)
        else:
            assert w["force_mean"] > 0.05 and w["share_above"] > 0.5, (c, f)
        assert s["controller_ms"] > 0 and s["frames"] == 40
    assert summ[("pd", "shipped", 1.0)]["resets"] == 0 and summ[("pd", "shipped", 1.0)]["clip_success"] == 1.0
    assert all(r["foot_fit"] for r in saved["rows"] if r["feet"] == "refit")
    doc = tmp_path / "physics.md"
    doc.write_text(f"before\n{mod.DOC_BEGIN}\nold\n{mod.DOC_END}\nafter\n")
    mod.main(["--render", str(out), "--write-doc", str(doc)])
    text = doc.read_text()
    assert text.startswith("before\n") and text.endswith("\nafter\n") and "old" not in text
    assert "| root bound (m g) | PD, refitted feet | ID-NNLS | MJID | SIMBICON | MPC | PD, built feet |" in text and "not met." in text


def test_test_split_tables_only_from_a_released_state(tmp_path):
    """eval.release.release_record: the val split runs from any state; the test split (not --smoke) only from clean
    code at a git tag, and --release must name a tag at HEAD; the table scripts check it before any work."""
    from pomp_jax.errors import PompInputError
    from pomp_jax.eval.release import release_record

    clean, dirty = {"commit": "a" * 40, "dirty": False}, {"commit": "a" * 40, "dirty": True}
    assert release_record("val", state=dirty, tags=[])["release"] is None
    assert release_record("test", smoke=True, state=dirty, tags=[])["release"] is None
    assert release_record("test", state=clean, tags=["v1"]) == {"split": "test", "release": "v1", "tags": ["v1"],
                                                                "code": clean}
    assert release_record("test", "v1", state=clean, tags=["v0", "v1"])["release"] == "v1"
    for kw in (dict(state=dirty, tags=["v1"]), dict(state=clean, tags=[]), dict(state=clean, tags=["v0", "v1"])):
        with pytest.raises(PompInputError):
            release_record("test", **kw)
    with pytest.raises(PompInputError, match="release"):
        release_record("val", "v2", state=clean, tags=["v1"])
    missing = str(tmp_path / "no-dataset")                # refused before the dataset is opened
    for script, extra in (("table1_quality", []), ("table2_penetration", []), ("table3_tracking", [])):
        with pytest.raises(PompInputError, match="release"):
            _script(script).main([missing, "--split", "test", "--release", "not-a-tag-anywhere", *extra])


def test_ablation_smoke_and_its_section(work):
    """experiments/ablation.py --smoke: the defaults and the paper's loop (every inference-time departure off) on
    the smoke model with an untrained phase module, C MuJoCo; the rollout settings differ exactly in the switched
    fields; the training-time departures are listed as not measured; make_results renders the table and the
    defaults' margins from the JSON."""
    mod = _script("ablation")
    res = mod.main(["--smoke", "--work", str(work / "abl"), "--seeds", "0", "--rows", "defaults",
                    "all off (the paper's loop)"])
    saved = json.loads((work / "abl" / "ablation.json").read_text())
    assert saved["smoke"] and saved["seeds"] == [0]
    assert set(saved["rows"]) == {"defaults", "all off (the paper's loop)", "self-distillation term off",
                                  "everything off (the paper as written)"}
    paper = saved["rows"]["everything off (the paper as written)"]       # the retrained checkpoint, the loop all off
    assert paper["switched"] == {"diffusion_weight": 0.0, "phase_smoothing": 0.0, "window_mode": "hold",
                                 "input_clip": None} and paper["retrained"]
    assert paper["model_files"]["kinematic"] == saved["rows"]["self-distillation term off"]["model_files"]["kinematic"]
    assert saved["rollout_setting"]["everything off (the paper as written)"]["input_clip"] is None
    # the training-time row: its own (retrained) checkpoint, evaluated with the loop's defaults
    nd = saved["rows"]["self-distillation term off"]
    assert nd["retrained"] and nd["switched"] == {"diffusion_weight": 0.0}
    assert all("training_seed" in row for row in saved["rows"].values())      # None: untrained smoke checkpoints
    assert nd["model_files"]["kinematic"]["sha256"] != saved["model_files"]["kinematic"]["sha256"]
    assert saved["rollout_setting"]["self-distillation term off"]["phase_smoothing"] == 0.75
    d, off = saved["rollout_setting"]["defaults"], saved["rollout_setting"]["all off (the paper's loop)"]
    assert (d["phase_smoothing"], d["window_mode"], d["input_clip"]) == (0.75, "fade", 2.0)
    assert (off["phase_smoothing"], off["window_mode"], off["input_clip"]) == (0.0, "hold", None)
    assert {k for k in d if d[k] != off[k]} == {"phase_smoothing", "window_mode", "input_clip"}
    for row in saved["rows"].values():
        m = row["mean"]
        assert m["foot_skating"] >= 0 and m["jerk"] > 0 and 0 <= m["success_rate"] <= 1
        assert 0 <= m["ext_share_above"] <= 1 and row["range"]["jerk"][0] == row["range"]["jerk"][1] == m["jerk"]
    assert list(saved["not_measured"]) == ["cos^2 penalty for raw <w_i, w_j>"] and saved["model_files"]["pae"]["sha256"]
    assert res["mocap"]["jerk"] > 0
    text = _script("make_results").main([str(work / "abl" / "ablation.json"), "--out", str(work / "abl.md")])
    assert "## The loop's departures from the paper, on and off" in text and "| defaults | (the loop's defaults) |" in text
    assert "| cos^2 penalty for raw <w_i, w_j> | not measured: training" in text and "- jerk (m/s^3): defaults" in text
    assert "| self-distillation term off | diffusion_weight -> 0.0 (retrained) |" in text


def test_recognition_smoke_forces_each_label_and_reads_the_encoder_heads(tmp_path):
    """experiments/recognition.py --smoke: every style and content label of the (synthetic) vocabulary is asked
    for in turn; each accuracy is a share of the generated windows, the mocap row the encoder on the clips' own
    windows; a label outside the model's is refused by name."""
    from pomp_jax.errors import PompInputError

    res = _script("recognition").main(["--smoke", "--work", str(tmp_path)])
    saved = json.loads((tmp_path / "recognition.json").read_text())
    assert saved["smoke"] is True and set(saved["tables"]) == {"content", "style"}
    r = saved["results"]["POMP"]
    for what in ("content", "style"):
        acc = r[what]["per_label_accuracy"]
        assert set(acc) and all(0.0 <= v <= 1.0 for v in acc.values())
        assert all(r[what]["windows"][k] >= 1 for k in acc)
        k, n = r[what]["reproduced"].split("/")
        assert int(n) == len(acc) and int(k) == len(r[what]["labels"]) and set(r[what]["labels"]) <= set(acc)
        assert res["target_met"]["POMP"][what] == all(v >= 0.7 for v in acc.values())
    text = _script("make_results").main([str(tmp_path / "recognition.json"), "--out", str(tmp_path / "r.md")])
    assert "## Styles and contents recognised in the generated motion" in text and "| style asked for |" in text


def test_kinematic_rollouts_smoke(work):
    """experiments/kinematic_rollouts.py --smoke: rows per checkpoint x phase x terrain with falls and the phase
    actually fed back (the smoke data has no aligned PAE, so the module's rows say so)."""
    res = _script("kinematic_rollouts").main(["--smoke", "--work", str(work / "kin"), "--terrains", "flat"])
    saved = json.loads((work / "kin" / "kinematic_rollouts.json").read_text())
    assert saved["smoke"] and set(saved["rows"]) == set(res["rows"]) and len(res["rows"]) == 2
    for r in saved["rows"].values():
        assert 0.0 <= r["fallen_share"] <= 1.0 and r["phase_fed"] == "predicted phase"
        assert 0.0 <= r["penetration"] <= 1.0


def test_demo_table_reads_demo_metrics(tmp_path):
    """``experiments/demo_table.py``: one row per ``pomp demo`` output, read from its metrics.json; a folder without
    one is a clear error."""
    mod = _script("demo_table")
    from pomp_jax.errors import DatasetError
    m = {"frames": 480, "seed": 2, "controller": "mpc", "root_bound": 0.0, "frames_per_second": 9.5,
         "command": "pomp demo --controller mpc --seed 2 --run-from 0.5", "code": {"commit": "abc"},
         "per_character": [{"fell": True, "first_fall_frame": 250, "fallen_frames": 30}],
         "path_following": {"mean": {"progress_m": 12.5, "path_length_m": 19.5, "cross_track_mean_m": 0.3}},
         "external_wrench": {"outside_push": {"share_above": 0.0}}}
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "metrics.json").write_text(json.dumps(m))
    rows = mod.main([str(tmp_path / "a"), "--labels", "mpc seed 2", "--out", str(tmp_path / "t.json")])
    r = rows[0]
    assert (r["run"], r["run_from"], r["fell"], r["first_fall_frame"], r["progress_m"]) == ("mpc seed 2", 0.5, True,
                                                                                             250, 12.5)
    assert json.loads((tmp_path / "t.json").read_text())["rows"][0]["code"] == {"commit": "abc"}
    assert "yes (250) | 30 of 480" in mod.markdown(rows) and "0.0 %" in mod.markdown(rows)
    (tmp_path / "b").mkdir()
    with pytest.raises(DatasetError, match="metrics.json"):
        mod.row(tmp_path / "b")

"""docs/results.md is exactly what experiments/make_results.py writes from the committed JSON results, so no number
on the page is typed by hand or left behind by a rerun."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_results_page_is_generated_from_the_committed_json(tmp_path):
    sys.path.insert(0, str(REPO / "experiments"))
    try:
        make_results = importlib.import_module("make_results")
        text = make_results.main(["--out", str(tmp_path / "results.md")])
    finally:
        sys.path.remove(str(REPO / "experiments"))
    committed = (REPO / "docs" / "results.md").read_text()
    assert text == committed, ("docs/results.md differs from what experiments/make_results.py writes: run "
                               "`.venv/bin/python experiments/make_results.py` and commit the page")


def test_table1_over_training_seeds_gives_mean_sd_and_the_two_sd_margin():
    """The seeds section (make_results.seeds_section): every model of Table 1 (PFNN included) per training seed,
    mean +- sample sd over the seeds, and per measure whether each gap is more than twice the seed sd."""
    sys.path.insert(0, str(REPO / "experiments"))
    try:
        make_results = importlib.import_module("make_results")
    finally:
        sys.path.remove(str(REPO / "experiments"))

    def run(seed, fmd):
        return {"dataset": "/d", "split": "test", "command": f"table1 seed {seed}", "details": {
            m: {"fmd": f, "foot_skating": 0.3, "jerk": 800.0, "root_path_error_m": 1.0, "training_seed": seed}
            for m, f in fmd.items()}}
    runs = [run(0, {"pomp": 150.0, "pomp-moe": 200.0, "pfnn": 210.0}),
            run(1, {"pomp": 160.0, "pomp-moe": 210.0, "pfnn": 200.0}),
            run(2, {"pomp": 170.0, "pomp-moe": 220.0, "pfnn": 190.0})]
    text = "\n".join(make_results.seeds_section(runs[0], runs[1:]))
    assert "| POMP, mean ± sd of 3 seeds | 160.0 ± 10.0 |" in text and "| PFNN, training seed 2 | 190 |" in text
    assert "FMD, mean over seeds (lower is better): POMP < PFNN by 40 (more than twice the seed sd 10)" in text
    assert "PFNN < POMP-MoE by 10 (less than twice the seed sd 10)" in text

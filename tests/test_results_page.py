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

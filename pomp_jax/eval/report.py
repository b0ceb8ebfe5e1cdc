"""Markdown tables from metric results (docs/results.md) and ``pomp eval``'s table and JSON.

``results`` maps a row name (a model, a run) to a dict of metric name -> value. Values may be Python or
NumPy/JAX scalars, ints, strings, bools, or None (shown as an em dash).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from pomp_jax.eval.metrics import format_param_count

# Default formats for the metric names used in pomp_jax.eval (value -> cell text).
DEFAULT_FORMATS: dict[str, str] = {
    "fmd": "{:.2f}",
    "foot_skating": "{:.3f}",
    "jerk": "{:.0f}",
    "penetration": "{:.1%}",
    "floating": "{:.1%}",
    "fallen_share": "{:.1%}",
    "success_rate": "{:.1%}",
    "mpjpe_mm": "{:.1f}",
    "mpjpe_success_mm": "{:.1f}",
    "runtime_ms": "{:.2f}",
    "ext_force_mean": "{:.3f}",
    "ext_share_above": "{:.1%}",
}


def _to_python(value: Any) -> Any:
    if hasattr(value, "shape") and getattr(value, "shape", None) == ():
        value = value.item()
    return value


def format_value(value: Any, fmt: str | None = None) -> str:
    """One cell: None/NaN -> '—', bool -> 'yes'/'no', int -> with no decimals, float -> ``fmt`` or
    4 significant digits, other -> str()."""
    value = _to_python(value)
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float) and math.isnan(value):
        return "—"
    if fmt is not None and isinstance(value, (int, float)):
        return fmt.format(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(results: Mapping[str, Mapping[str, Any]], *, columns: Sequence[str] | None = None,
                   headers: Mapping[str, str] | None = None, formats: Mapping[str, str] | None = None,
                   row_header: str = "Model") -> str:
    """A GitHub-markdown table with one row per entry of ``results``.

    columns: metric names in order (default: first-seen order over all rows); a metric missing in a row
    shows '—'. headers: display names per metric (e.g. {"fmd": "FMD ↓"}). formats: format strings per
    metric, overriding DEFAULT_FORMATS.
    """
    if columns is None:
        seen: dict[str, None] = {}
        for row in results.values():
            for k in row:
                seen.setdefault(k, None)
        columns = list(seen)
    headers = dict(headers or {})
    fmts = {**DEFAULT_FORMATS, **(formats or {})}
    head = [row_header] + [headers.get(c, c) for c in columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * len(columns)) + "|"]
    for name, row in results.items():
        cells = [format_value(name)] + [format_value(row.get(c), fmts.get(c)) for c in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


ROW_KEYS = ("fmd", "foot_skating", "jerk", "penetration", "collider_penetration", "floating", "fallen_share",
            "root_path_error_m", "success_rate", "mpjpe_mm", "ext_force_mean", "ext_share_above", "runtime_ms",
            "n_params")
HEADERS = {"fmd": "FMD", "foot_skating": "skating (m/s)", "jerk": "jerk (m/s^3)",
           "penetration": "penetration", "collider_penetration": "collider pen.", "floating": "floating",
           "fallen_share": "fallen", "root_path_error_m": "path err (m)", "success_rate": "track success",
           "mpjpe_mm": "track MPJPE (mm)",
           "ext_force_mean": "ext. F/mg", "ext_share_above": "ext. > 5 %",
           "runtime_ms": "ms/frame", "n_params": "params"}


def result_table(res: dict) -> str:
    """Markdown table of an ``evaluate`` result: the model row, the mocap reference row and (datasets with
    ``pomp simulate``'s slots) the replayed mocap's row. The external wrench on the root (outside pushes: mean
    |F| / (m g) and the share of physics steps above 5 %) is the model row's, empty without a simulator; "fallen":
    the share of metric frames with the root below half its standing height (``scoring.falls``)."""
    row = {k: res.get(k) for k in ROW_KEYS}
    ew = (res.get("external_wrench") or {}).get("outside_push") or {}
    row["ext_force_mean"], row["ext_share_above"] = ew.get("force_mean"), ew.get("share_above")
    row["n_params"] = format_param_count(res["n_params"])
    row["fallen_share"] = (res.get("falls") or {}).get("fallen_share")
    mocap = dict(res["mocap"], fmd=res.get("fmd_mocap"),
                 fallen_share=(res["mocap"].get("falls") or {}).get("fallen_share"))
    rows = {res["model"]: row, "mocap (same clips)": mocap}
    if res.get("replay") is not None:
        rows["replayed mocap (simulator)"] = dict(res["replay"], fmd=res.get("fmd_replay"))
    return markdown_table(rows, columns=list(ROW_KEYS), headers=HEADERS)


def jsonable(res: dict) -> dict:
    """The result without private entries (keys starting with _)."""
    return {k: v for k, v in res.items() if not k.startswith("_")}


__all__ = ["DEFAULT_FORMATS", "ROW_KEYS", "HEADERS", "format_value", "markdown_table", "result_table", "jsonable"]

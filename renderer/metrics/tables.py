"""The rows of the scoring commands' CSV files and printed tables, from their results.

``score_clips`` and ``score_meshes`` return JSON-like results; these functions lay them out
as rows, and ``renderer.core.output`` writes the rows (one CSV and table spelling for every
command). Headings and number formats come from the metric registry.
"""

from __future__ import annotations

from typing import Any

from renderer.metrics.registry import METRICS

Rows = tuple[list[str], list[list[Any]]]


def clip_csv(result: dict[str, Any]) -> Rows:
    """score-clips --csv: one row per frame per distorted clip."""
    names = result["metrics"]
    rows = []
    for res in result["results"]:
        columns = [res["metrics"][m]["per_frame"] for m in names]
        for i, values in enumerate(zip(*columns, strict=True)):
            rows.append([res["distorted"], i, *(f"{v:.6f}" for v in values)])
    return ["distorted", "frame", *names], rows


def clip_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """score-clips' table: (title lines, rows), each metric's mean (min..max)."""
    names = result["metrics"]
    rows = [["distorted", "frames", *(f"{METRICS[m].heading} mean (min..max)" for m in names)]]
    for res in result["results"]:
        cells = [res["distorted"], str(res["frames"])]
        for m in names:
            s = res["metrics"][m]
            f = METRICS[m].format
            cells.append(f"{f(s['mean'])} ({f(s['min'])}..{f(s['max'])})")
        rows.append(cells)
    title = [f"reference: {result['reference']} (channel {result['channel']})"]
    if result.get("luma"):
        title.append(f"luma: {result['luma']}")
    return title, rows


def mesh_csv(result: dict[str, Any]) -> Rows:
    """score-meshes --csv: one row per distorted model, full-precision values."""
    names = result["metrics"]
    rows = [[res["distorted"], *(repr(res["metrics"][m]["value"]) for m in names)]
            for res in result["results"]]
    return ["distorted", *names], rows


def mesh_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """score-meshes' table: (title lines, rows)."""
    names = result["metrics"]
    rows = [["distorted", *(METRICS[m].heading for m in names)]]
    for res in result["results"]:
        rows.append([res["distorted"], *(METRICS[m].format(res["metrics"][m]["value"])
                                         for m in names)])
    return [f"reference: {result['reference']}"], rows

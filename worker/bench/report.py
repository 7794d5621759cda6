"""Benchmark report: per-case scores as a Markdown table (paper-comparable units) and JSON.

A score dict holds any of these keys (missing ones print as "-"):
    case (str), method (str), p2s_mm (seed 000 Table 4.1: mean point-to-surface, mm, after
    height scaling + translation ICP), chamfer_mm, normal_consistency, p2s_mm_icp and
    chamfer_mm_icp (seed 001 Table 2: the same after ICP under rotation too, the
    single-image case), limbs_missing (body parts a clothed mesh lost), mpjpe_mm and
    pa_mpjpe_mm (seed 002 Table 1: pelvis-relative MPJPE, mm), head_p2s_mm, head_chamfer_mm,
    head_local_p2s_mm and head_video_p2s_mm (the head aligned on its own, in the body video
    and in the head video, `worker.bench.parts`), hands_video_p2s_mm (each hand rigidly
    aligned in its own video), hands_p2s_mm, hands_chamfer_mm (seed 004
    Table 1 gives head/hands/total P2S and CD in
    cm: printed as cm), landmark_px_720p (the parts job's FaceMesh landmark reprojection on
    held-out head frames, px scaled to a 720-pixel-high frame), iou, psnr_db, runtime_s.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

# (header, key, scale, decimals)
COLUMNS: tuple[tuple[str, str, float, int], ...] = (
    ("P2S mm [000 T4.1]", "p2s_mm", 1.0, 1),
    ("CD mm", "chamfer_mm", 1.0, 1),
    ("NC", "normal_consistency", 1.0, 3),
    ("P2S mm, ICP [001 T2]", "p2s_mm_icp", 1.0, 1),
    ("CD mm, ICP", "chamfer_mm_icp", 1.0, 1),
    ("Limbs lost", "limbs_missing", 1.0, 0),
    ("MPJPE mm [002 T1]", "mpjpe_mm", 1.0, 1),
    ("PA-MPJPE mm", "pa_mpjpe_mm", 1.0, 1),
    ("Head P2S cm [004 T1]", "head_p2s_mm", 0.1, 2),
    ("Head CD cm", "head_chamfer_mm", 0.1, 2),
    ("Head P2S cm, head aligned", "head_local_p2s_mm", 0.1, 2),
    ("Head P2S cm, head video", "head_video_p2s_mm", 0.1, 2),
    ("Hands P2S cm", "hands_p2s_mm", 0.1, 2),
    ("Hands P2S cm, hand video", "hands_video_p2s_mm", 0.1, 2),
    ("Hands CD cm", "hands_chamfer_mm", 0.1, 2),
    ("Total P2S cm", "p2s_mm", 0.1, 2),
    ("Total CD cm", "chamfer_mm", 0.1, 2),
    ("FaceMesh px @720p", "landmark_px_720p", 1.0, 2),
    ("IoU", "iou", 1.0, 3),
    ("PSNR dB", "psnr_db", 1.0, 2),
    ("Runtime s", "runtime_s", 1.0, 1),
)


def _cell(value: Any, scale: float, decimals: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, int | float):
        return f"{float(value) * scale:.{decimals}f}"
    return str(value)


def _mean(scores: list[dict[str, Any]], key: str) -> float | None:
    vals = [float(s[key]) for s in scores if isinstance(s.get(key), int | float)
            and not math.isnan(float(s[key]))]
    return sum(vals) / len(vals) if vals else None


def markdown_table(scores: list[dict[str, Any]], with_mean: bool = True) -> str:
    """Markdown table, one row per score dict (plus a mean row), columns as `COLUMNS`.

    Columns that no score fills are left out.
    """
    cols = [c for c in COLUMNS if any(c[1] in s for s in scores)]
    header = ["Case", "Method"] + [c[0] for c in cols]
    rows = [[str(s.get("case", "?")), str(s.get("method", "doppel"))]
            + [_cell(s.get(k), sc, d) for _, k, sc, d in cols] for s in scores]
    if with_mean and len(scores) > 1:
        rows.append(["**mean**", ""] + [_cell(_mean(scores, k), sc, d) for _, k, sc, d in cols])
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]

    def line(r: list[str]) -> str:
        return "| " + " | ".join(x.ljust(w) for x, w in zip(r, widths, strict=True)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep] + [line(r) for r in rows])


def write_report(scores: list[dict[str, Any]], json_path: str | Path,
                 markdown_path: str | Path | None = None, echo: bool = True) -> str:
    """Write scores (and their means) as JSON, optionally the table as Markdown; print it.

    Returns the Markdown table.
    """
    table = markdown_table(scores)
    keys = sorted({k for s in scores for k, v in s.items() if isinstance(v, int | float)})
    doc = {"units": {"*_mm": "millimetres", "psnr_db": "dB", "runtime_s": "seconds"},
           "cases": scores, "mean": {k: _mean(scores, k) for k in keys}}
    Path(json_path).write_text(json.dumps(doc, indent=1, allow_nan=True))
    if markdown_path is not None:
        Path(markdown_path).write_text(table + "\n")
    if echo:
        print(table)
    return table

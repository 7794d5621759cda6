"""The benchmark report: aligned Markdown columns in the papers' units, and JSON."""

from __future__ import annotations

import json

from worker.bench.report import markdown_table, write_report


def test_table_converts_units_and_lines_up(tmp_path):
    scores = [
        {"case": "self_rotation", "p2s_mm": 17.4, "chamfer_mm": 19.0, "mpjpe_mm": 16.82,
         "head_p2s_mm": 5.9, "iou": 0.9512},
        {"case": "walking", "p2s_mm": 20.0, "mpjpe_mm": float("nan")},
    ]
    table = markdown_table(scores)
    lines = table.splitlines()
    assert len({len(x) for x in lines}) == 1  # every row has the same width
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    row = dict(zip(header, [c.strip() for c in lines[2].strip("|").split("|")], strict=True))
    assert row["P2S mm [000 T4.1]"] == "17.4"
    assert row["Total P2S cm"] == "1.74"
    assert row["Head P2S cm [004 T1]"] == "0.59"
    assert row["MPJPE mm [002 T1]"] == "16.8"
    walk = dict(zip(header, [c.strip() for c in lines[3].strip("|").split("|")], strict=True))
    assert walk["MPJPE mm [002 T1]"] == "-" and walk["IoU"] == "-"
    mean = dict(zip(header, [c.strip() for c in lines[4].strip("|").split("|")], strict=True))
    assert mean["P2S mm [000 T4.1]"] == "18.7"
    assert "PSNR dB" not in header  # no score has it
    write_report(scores, tmp_path / "r.json", tmp_path / "r.md", echo=False)
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["mean"]["p2s_mm"] == 18.7 and len(doc["cases"]) == 2
    assert (tmp_path / "r.md").read_text().strip() == table

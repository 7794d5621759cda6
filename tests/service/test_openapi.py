"""Schemathesis over the API's own OpenAPI document, against the real server the suite
starts: every check on, a bounded number of examples per operation, and no server error,
undocumented status code or media type, or 405 without a right ``Allow``."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.real

# What must never show, by schemathesis' failure codes: ST101 server error, ST103
# undocumented status code, ST105 undocumented media type, ST204/ST205 405 and its Allow.
FORBIDDEN = {"ST101", "ST103", "ST105", "ST204", "ST205"}
EXAMPLES = 15


def test_schemathesis_finds_no_server_error_or_undocumented_answer(client, api, tmp_path):
    report = tmp_path / "schemathesis.json"
    out = subprocess.run(
        [sys.executable, "-m", "schemathesis.cli", "run", f"{api.url}/openapi.json",
         "--checks", "all", "--max-examples", str(EXAMPLES), "--seed", "12",
         "--workers", "1", "--no-shrink", "--request-timeout", "30",
         "--report", "json", "--report-json-path", str(report)],
        capture_output=True, text=True, timeout=300,
    )
    assert report.exists(), out.stdout[-3000:] + out.stderr[-3000:]
    doc = json.loads(report.read_text())
    assert doc["complete"] and doc["operations"]["tested"] == doc["operations"]["total"] >= 11
    assert doc["test_cases"]["generated"] > 100
    assert not doc["errors"], doc["errors"]
    bad = [f for f in doc["failures"] if f["code"] in FORBIDDEN]
    assert not bad, json.dumps(bad, indent=1) + out.stdout[-6000:]

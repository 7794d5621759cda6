"""`doppel bench load` runs against its own private API and prints its table."""

from __future__ import annotations

import subprocess
import sys

import pytest

from cli.load import percentile, run_load
from tests.servers import ROOT


def test_load_command_prints_a_row_per_route():
    out = subprocess.run(
        [sys.executable, "-m", "cli", "bench", "load", "--rate", "40", "--clients", "2",
         "--duration", "1", "--max-requests", "20"],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert lines[-4].startswith("| route | rate asked | rate achieved | requests | p50 ms")
    rows = {line.split(" | ")[0][2:]: line.strip("|").split("|") for line in lines[-2:]}
    assert set(rows) == {"GET /v1/jobs/{id}", "GET /v1/jobs"}
    for cells in rows.values():
        assert int(cells[3]) == 20 and int(cells[7]) == 0  # all sent, none failed


def test_load_only_targets_loopback():
    with pytest.raises(ValueError, match="loopback"):
        run_load("http://example.com", {"x": "/"}, 1, 1, 1, 1)


def test_percentile_is_nearest_rank():
    values = [float(v) for v in range(1, 101)]
    assert percentile(values, 50) == 50 and percentile(values, 99) == 99
    assert percentile(values, 100) == 100 and percentile([7.0], 99) == 7

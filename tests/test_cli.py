"""The `doppel` command: an in-process run and the demo through the real service."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.helpers.noise import third_party_lines
from tests.servers import ROOT

pytestmark = pytest.mark.real


def doppel(*args: str, cwd=ROOT, timeout=300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DOPPEL_")}
    out = subprocess.run([sys.executable, "-m", "cli", *args], cwd=cwd, env=env,
                         capture_output=True, timeout=timeout)
    # decoded by hand: text mode would turn the progress line's carriage returns into newlines
    return subprocess.CompletedProcess(out.args, out.returncode, out.stdout.decode(),
                                       out.stderr.decode())


def test_run_writes_the_artifacts_with_a_progress_bar(tmp_path, clips):
    out = doppel("run", str(clips["real"]), "--kind", "monocular", "--options",
                 '{"max_frames": 30, "until": "perception"}', "--out", str(tmp_path / "o"))
    assert out.returncode == 0, out.stderr[-3000:]
    assert "100.0%" in out.stderr and "perception" in out.stderr
    assert third_party_lines(out.stderr) == [] and third_party_lines(out.stdout) == []
    # the progress line is redrawn in place: no newline between its updates
    assert out.stderr.count("\n") <= 3 + out.stderr.count("warning:"), out.stderr
    names = {p.name for p in (tmp_path / "o").iterdir()}
    assert {"keypoints.json", "preview.png", "metrics.json"} <= names
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["input"]["frames_sampled"] == 27  # 53 frames, every 2nd
    assert m["perception"]["detection_rate"] > 0.9


def test_run_reports_bad_input_with_its_code(tmp_path, clips):
    out = doppel("run", str(clips["no_person"]), "--out", str(tmp_path / "o"))
    assert out.returncode == 1
    assert "no_person" in out.stderr and "lighting" in out.stderr


def test_invalid_options_exit_2_with_a_message(tmp_path, clips, capsys):
    from cli.main import main

    for args, said in (
            (["run", str(clips["real"]), "--out", str(tmp_path / "o"),
              "--options", '{"texture_size": 256}'],
             "invalid --options: texture_size: Input should be 512, 1024 or 2048"),
            (["bench", "speed", str(clips["real"]), "--out", str(tmp_path / "s"),
              "--options", "{not json"], "invalid --options: not JSON"),
            (["bench", "run", "--out", str(tmp_path / "s"), "--solvers", "learned,fast"],
             "unknown solver in learned,fast; choose from learned, classical"),
            (["bench", "run", "--out", str(tmp_path / "s"), "--variants", "fast"],
             "unknown variant in fast; choose from full, no_refinement, naked")):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert said in err and "tagged-union" not in err, err  # the option, not our types
    assert not (tmp_path / "s").exists()  # nothing ran


def test_run_names_a_missing_file_or_a_folder_without_a_traceback(tmp_path, capsys):
    from cli.main import main

    for f in (tmp_path / "nothere.mp4", tmp_path):
        assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert f"no such file: {f}" in err and "Traceback" not in err


def test_demo_runs_the_main_job_through_the_service(tmp_path):
    out = doppel("demo", "--out", str(tmp_path / "demo"), "--options", '{"until": "perception"}',
                 cwd=tmp_path.parent)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "succeeded" in out.stdout
    assert third_party_lines(out.stderr) == [] and third_party_lines(out.stdout) == []
    job = json.loads((tmp_path / "demo" / "job.json").read_text())
    assert job["state"] == "succeeded" and job["worker"]
    assert (tmp_path / "demo" / "keypoints.json").stat().st_size > 1000

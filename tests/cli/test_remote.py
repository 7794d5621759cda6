"""`doppel submit` against the session's real API and worker."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from doppel.redis_server import free_port
from tests.helpers.jobs import QUICK
from tests.helpers.noise import third_party_lines
from tests.helpers.stacks import stack_env
from tests.servers import ROOT, Api

pytestmark = pytest.mark.real


def submit(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DOPPEL_")}
    out = subprocess.run([sys.executable, "-m", "cli", "submit", *args], cwd=ROOT, env=env,
                         capture_output=True, timeout=timeout)
    # decoded by hand: text mode would turn the progress line's carriage returns into newlines
    return subprocess.CompletedProcess(out.args, out.returncode, out.stdout.decode(),
                                       out.stderr.decode())


def test_submit_uploads_follows_and_downloads(api, worker, clips, tmp_path):
    out = submit(str(clips["small"]), "--server", api.url, "--options",
                 json.dumps({k: v for k, v in QUICK.items() if k != "kind"}),
                 "--out", str(tmp_path / "o"))
    assert out.returncode == 0, out.stderr[-3000:]
    assert "100.0%" in out.stderr
    bar = out.stderr.split("\n")[1]  # after the upload line: the bar, redrawn in place
    assert bar.count("\r[") > 1 and bar.rstrip().endswith("100.0% eta    0s"), out.stderr
    assert third_party_lines(out.stderr) == []
    job = json.loads((tmp_path / "o" / "job.json").read_text())
    assert job["state"] == "succeeded"
    kp = json.loads((tmp_path / "o" / "keypoints.json").read_text())
    assert kp  # the artifact itself, downloaded
    assert {"keypoints.json", "preview.png", "metrics.json"} <= \
        {p.name for p in (tmp_path / "o").iterdir()}
    # the session's `doppel worker` (which ran MediaPipe) and `doppel serve` logged none
    # of MediaPipe's, absl's or protobuf's lines either
    for log in (worker.log, api.log):
        assert third_party_lines(log.read_text(errors="replace")) == [], log


def test_submit_exit_codes(api, worker, clips, tmp_path):
    failed = submit(str(clips["no_person"]), "--server", api.url, "--options",
                    '{"until": "perception"}', "--out", str(tmp_path / "f"))
    assert failed.returncode == 1, failed.stderr[-2000:]
    assert "no_person" in failed.stderr
    assert json.loads((tmp_path / "f" / "job.json").read_text())["state"] == "failed"
    refused = submit(str(clips["small"]), "--server", api.url, "--options",
                     '{"max_frames": 1}', "--out", str(tmp_path / "r"))
    assert refused.returncode == 4 and "invalid_options" in refused.stderr
    gone = submit(str(clips["small"]), "--server", f"http://127.0.0.1:{free_port()}",
                  "--out", str(tmp_path / "u"), timeout=60)
    assert gone.returncode == 5 and "could not be reached" in gone.stderr


@pytest.fixture(scope="module")
def keyed_api(root, redis_server):
    """An API whose keyring holds one key (no worker: nothing here needs one)."""
    env = stack_env(root, "remote-keys", redis_server.url.rsplit("/", 1)[0] + "/11")
    made = subprocess.run([sys.executable, "-m", "cli", "keys", "create", "--name", "remote"],
                          env={**os.environ, **env}, cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert made.returncode == 0, made.stderr
    assert "webhook secret" in made.stderr and "whsec_" in made.stderr  # shown once
    a = Api(env, root / "api-remote-keys.log").start()
    yield a, made.stdout.strip()
    a.stop()


def test_submit_sends_the_key(keyed_api, clips, tmp_path):
    api, token = keyed_api
    anon = submit(str(clips["small"]), "--server", api.url, "--out", str(tmp_path / "a"))
    assert anon.returncode == 4 and "unauthorized" in anon.stderr
    # with the key the upload gets past access control to the file check
    keyed = submit(str(clips["empty"]), "--server", api.url, "--key", token,
                   "--out", str(tmp_path / "k"))
    assert keyed.returncode == 4 and "empty_file" in keyed.stderr, keyed.stderr

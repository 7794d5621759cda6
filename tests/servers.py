"""Real servers for the tests: Redis, SeaweedFS (S3), the API and RQ workers, each a
child process on loopback, started and stopped by fixtures in conftest.py."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from cli.ready import wait_ready
from doppel.redis_server import free_port

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"


def wait_port(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on {port} after {timeout_s} s")


class SeaweedS3:
    """`weed mini` with an S3 gateway that checks signatures."""

    ACCESS, SECRET = "doppeltest", "doppel-test-secret-key"

    def __init__(self, root: Path) -> None:
        self.root = root
        self.port = free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> SeaweedS3:
        exe = shutil.which("weed") or str(Path(sys.executable).parent / "weed")
        data = self.root / "data"
        data.mkdir(parents=True, exist_ok=True)
        cfg = self.root / "s3.json"
        cfg.write_text(json.dumps({"identities": [{
            "name": "app",
            "credentials": [{"accessKey": self.ACCESS, "secretKey": self.SECRET}],
            "actions": ["Admin", "Read", "Write", "List", "Tagging"],
        }]}))
        ports = {k: free_port() for k in ("master", "volume", "filer", "admin")}
        self.proc = subprocess.Popen(
            [exe, "mini", f"-dir={data}", "-ip=127.0.0.1", "-ip.bind=127.0.0.1",
             f"-s3.port={self.port}", f"-s3.config={cfg}", "-webdav=false",
             "-admin.ui=false", "-s3.port.iceberg=0", "-s3.port.lance=0",
             f"-master.port={ports['master']}", f"-volume.port={ports['volume']}",
             f"-filer.port={ports['filer']}", f"-admin.port={ports['admin']}"],
            stdout=open(self.root / "weed.log", "wb"), stderr=subprocess.STDOUT,
            start_new_session=True,  # so stop() can end it and its children as a group
        )
        wait_port(self.port, 60, self.proc)
        # the gateway listens before the filer is ready: wait for a real answer
        import boto3

        c = boto3.client("s3", endpoint_url=self.endpoint, aws_access_key_id=self.ACCESS,
                         aws_secret_access_key=self.SECRET, region_name="us-east-1")
        deadline = time.monotonic() + 60
        while True:
            try:
                c.list_buckets()
                return self
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def env(self, bucket: str) -> dict[str, str]:
        return {
            "DOPPEL_STORAGE_BACKEND": "s3", "DOPPEL_S3_ENDPOINT_URL": self.endpoint,
            "DOPPEL_S3_BUCKET": bucket, "DOPPEL_S3_ACCESS_KEY": self.ACCESS,
            "DOPPEL_S3_SECRET_KEY": self.SECRET,
        }

    def stop(self) -> None:
        stop(self.proc)


def stop(proc: subprocess.Popen | None, sig: int = signal.SIGTERM) -> None:
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        return
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


def spawn(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """A `doppel ...` child in its own process group (so a test can kill it whole)."""
    full = {**os.environ, **env, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "cli", *args], env=full, cwd=ROOT,
                            stdout=open(log, "ab"), stderr=subprocess.STDOUT,
                            start_new_session=True)


class Api:
    """`doppel serve` without embedded workers, against the given Redis and store."""

    def __init__(self, env: dict[str, str], log: Path) -> None:
        self.env, self.log = env, log
        self.port = free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> Api:
        self.proc = spawn(["serve", "--port", str(self.port), "--no-embedded-worker"],
                          self.env, self.log)
        if not wait_ready(self.url, self.proc, 60):
            raise RuntimeError(f"API did not start; see {self.log}:\n"
                               + self.log.read_text()[-3000:])
        return self

    def stop(self) -> None:
        stop(self.proc)


class Worker:
    """`doppel worker` (a real RQ worker process)."""

    def __init__(self, env: dict[str, str], log: Path, name: str) -> None:
        self.env, self.log, self.name = env, log, name
        self.proc: subprocess.Popen | None = None

    def start(self) -> Worker:
        self.proc = spawn(["worker", "--name", self.name], self.env, self.log)
        return self

    def kill(self) -> None:
        """SIGKILL the worker and its work horse (RQ puts the horse in a process group of
        its own, so its descendants are found through /proc)."""
        victims = descendants(self.proc.pid)
        for pid in [self.proc.pid, *victims]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait(5)

    def stop(self) -> None:
        stop(self.proc)


def descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def wait_state(client: httpx.Client, job_id: str, states: set[str], timeout_s: float,
               stage: str | None = None) -> dict:
    """Poll until the job is in one of `states` (and at `stage`, if given)."""
    deadline = time.monotonic() + timeout_s
    job = {}
    while time.monotonic() < deadline:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job.get("state") in states and (stage is None or job.get("stage") == stage):
            return job
        if job.get("state") in ("succeeded", "failed", "cancelled"):
            raise AssertionError(f"job {job_id} ended {job['state']}, not in {states}: {job}")
        time.sleep(0.1)
    raise TimeoutError(f"job {job_id} not in {states} after {timeout_s} s: {job}")

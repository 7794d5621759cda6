"""`doppel bench load`: the API's read routes under a steady request rate.

An open-loop load: `clients` connections share the asked rate, each sending at fixed
times; a request's latency runs from the time it was due to be sent to the end of its
answer, so a server (or client) that falls behind shows in the percentiles instead of
slowing the load down. Bounded by a duration and a request count; loopback only.
"""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import httpx

from cli.ready import wait_ready

LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class Row:
    """One route's result. Latencies in milliseconds; rates in requests per second."""

    route: str
    rate_asked: float
    rate_achieved: float
    requests: int
    p50_ms: float
    p90_ms: float
    p99_ms: float
    errors: int


def percentile(sorted_ms: list[float], p: float) -> float:
    """The `p`-th percentile (0-100, nearest rank) of ascending values; nan when empty."""
    if not sorted_ms:
        return float("nan")
    k = max(0, min(len(sorted_ms) - 1, math.ceil(p / 100 * len(sorted_ms)) - 1))
    return sorted_ms[k]


async def _load(url: str, path: str, rate: float, clients: int, duration_s: float,
                max_requests: int, headers: dict[str, str]) -> Row:
    total = min(max_requests, max(1, int(rate * duration_s)))
    lat: list[float] = []
    errors = 0
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits,
                                 timeout=10) as c:
        await c.get(path)  # warm: the connections and the route
        t0 = time.perf_counter() + 0.05

        async def client(i: int) -> None:
            nonlocal errors
            for n in range(i, total, clients):
                due = t0 + n / rate
                wait = due - time.perf_counter()
                if wait > 0:
                    await asyncio.sleep(wait)
                try:
                    r = await c.get(path)
                    ok = r.status_code == 200
                except httpx.HTTPError:
                    ok = False
                lat.append((time.perf_counter() - due) * 1000)
                errors += not ok

        await asyncio.gather(*(client(i) for i in range(clients)))
        elapsed = time.perf_counter() - t0
    lat.sort()
    return Row(path, rate, len(lat) / elapsed, len(lat), percentile(lat, 50),
               percentile(lat, 90), percentile(lat, 99), errors)


def run_load(url: str, routes: dict[str, str], rate: float, clients: int, duration_s: float,
             max_requests: int, headers: dict[str, str] | None = None) -> list[Row]:
    """Load each route in turn (name -> path) at `rate` req/s from `clients` connections
    for `duration_s` seconds or `max_requests` requests, whichever ends first."""
    host = urlparse(url).hostname
    if host not in LOOPBACK:
        raise ValueError(f"doppel bench load only targets loopback, not {host}")
    rows = []
    for name, path in routes.items():
        row = asyncio.run(_load(url, path, rate, clients, duration_s, max_requests,
                                headers or {}))
        rows.append(Row(name, *list(row.__dict__.values())[1:]))
    return rows


def table(rows: list[Row]) -> str:
    """The rows as a Markdown table."""
    out = ["| route | rate asked | rate achieved | requests | p50 ms | p90 ms | p99 ms | errors |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r.route} | {r.rate_asked:g} | {r.rate_achieved:.1f} | {r.requests} | "
                   f"{r.p50_ms:.1f} | {r.p90_ms:.1f} | {r.p99_ms:.1f} | {r.errors} |")
    return "\n".join(out)


class LocalStack:
    """A private Redis with one API key and one job record, and `doppel serve` (no worker)
    on a free loopback port; for measuring without touching anyone's data."""

    def __init__(self, api_workers: int = 1) -> None:
        self.api_workers = api_workers
        self.dir = Path(tempfile.mkdtemp(prefix="doppel-load-"))

    def __enter__(self) -> LocalStack:
        from doppel import queue as q
        from doppel.records import now_iso
        from doppel.redis_server import EmbeddedRedis, free_port
        from doppel.settings import Settings
        from service.keys import KeyRing

        self.redis = EmbeddedRedis(data_dir=self.dir / "redis").start()
        settings = Settings(redis_url=self.redis.url, storage_dir=self.dir / "store")
        conn = q.connect(settings)
        self.token = KeyRing(conn, settings).create("load")
        now = now_iso()
        self.job_id = "load0000000000000000000000000000"
        q.records(conn, settings).create({
            "id": self.job_id, "kind": "monocular", "state": "running", "stage": "body fit",
            "stage_progress": 0.5, "progress": 0.4, "eta_s": 30.0, "created_at": now,
            "updated_at": now, "started_at": now, "finished_at": None, "worker": "w",
            "attempt": 1, "error": None, "warnings": [], "metrics": {},
            "options": {"kind": "monocular"},
            "inputs": [{"name": "me.mp4", "media_type": "video/mp4", "size": 1000,
                        "sha256": "0" * 64}],
            "owner": "load", "idempotency": None, "inputs_bytes": 1000,
        })
        self.port = free_port()
        env = {**os.environ, "DOPPEL_REDIS_URL": self.redis.url,
               "DOPPEL_STORAGE_DIR": str(self.dir / "store"),
               "DOPPEL_SPOOL_DIR": str(self.dir / "spool")}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cli", "serve", "--host", "127.0.0.1", "--port",
             str(self.port), "--no-embedded-worker", "--quiet",
             "--api-workers", str(self.api_workers)],
            env=env, stdout=open(self.dir / "api.log", "ab"), stderr=subprocess.STDOUT,
            start_new_session=True)
        if not wait_ready(self.url, self.proc, 60):
            self.__exit__()
            raise RuntimeError(f"the API did not start; see {self.dir / 'api.log'}")
        return self

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def __exit__(self, *exc: object) -> None:
        from cli.main import stop_group

        stop_group(self.proc)
        self.redis.stop()

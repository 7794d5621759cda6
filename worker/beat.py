"""A running job's liveness beat, from a small process of its own.

The beat used to come from a thread of the job's process. A stage can hold Python's GIL
for a long C call, and on a loaded machine that call takes seconds of wall time, so the
thread missed the key's lifetime and the reaper reported a live job lost (seen: a 24-frame
monocular job in its texture stage at load 20, with the tests' 4 s lifetime). A process
of its own is scheduled on its own; it stops when told to, or within one beat of the job's
process going away (killed, or out of memory).

Run as ``python -m worker.beat CONFIG_JSON``; `Heartbeat` in `worker.runner` starts it.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any

import redis

# the connection settings a beater takes from the job's Redis client (the rest: defaults)
CONNECTION_KEYS = ("host", "port", "db", "username", "password", "path")


def connection_settings(client: redis.Redis) -> dict[str, Any]:
    """The JSON-safe part of a client's connection settings (TCP or Unix socket)."""
    kw = client.connection_pool.connection_kwargs
    return {k: kw[k] for k in CONNECTION_KEYS if kw.get(k) is not None}


def client_from(settings: dict[str, Any]) -> redis.Redis:
    """A client for the same server as `connection_settings` read."""
    kw = dict(settings)
    if "path" in kw:
        kw["unix_socket_path"] = kw.pop("path")
    return redis.Redis(socket_timeout=2.0, socket_connect_timeout=2.0, **kw)


def run(config: dict[str, Any]) -> None:
    """Beat ``config["key"]`` (lifetime ``ttl_s``) every ``every_s`` seconds while the
    process ``parent`` is this one's parent. A Redis error skips a beat (the server may be
    restarting); the next one tries again."""
    client = client_from(config["connection"])
    key, every, ttl, parent = (config["key"], float(config["every_s"]), int(config["ttl_s"]),
                               int(config["parent"]))
    while os.getppid() == parent:
        try:
            client.set(key, "1", ex=ttl)
        except redis.RedisError:
            pass
        time.sleep(every)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    try:
        run(json.loads(args[0]))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()

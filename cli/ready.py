"""Waiting for an API process the command started to answer ``/readyz``."""

from __future__ import annotations

import subprocess
import time

import httpx


def wait_ready(url: str, proc: subprocess.Popen, timeout_s: float, every_s: float = 0.2
               ) -> bool:
    """True once ``GET {url}/readyz`` answers 200; False when `proc` exits first or
    `timeout_s` seconds pass. url: the API's base URL, e.g. ``http://127.0.0.1:8000``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return True
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(every_s)

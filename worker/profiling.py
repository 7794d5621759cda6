"""Wall time and peak resident memory of a stretch of code, for per-stage metrics."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass


def rss_bytes() -> int:
    """This process's resident set size now, bytes (Linux /proc; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            import os

            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


@dataclass
class Meter:
    """wall_s: seconds; peak_rss_mb: the highest RSS sampled, MiB."""

    wall_s: float = 0.0
    peak_rss_mb: float = 0.0


class measure:
    """Context manager sampling RSS every `interval_s` while its body runs."""

    def __init__(self, interval_s: float = 0.05) -> None:
        self.interval_s = interval_s
        self.meter = Meter()
        self._stop = threading.Event()
        self._peak = 0

    def _sample(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._peak = max(self._peak, rss_bytes())

    def __enter__(self) -> Meter:
        self._t0 = time.perf_counter()
        self._peak = rss_bytes()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self.meter

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._peak = max(self._peak, rss_bytes())
        self.meter.wall_s = time.perf_counter() - self._t0
        self.meter.peak_rss_mb = self._peak / 2**20

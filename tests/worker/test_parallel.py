"""`worker.parallel.map_frames`: the same results in order as a loop, from a closure over
arrays the workers inherit, and the workers' CPU time counted in `cpu_seconds`."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from doppel.settings import Settings
from worker.parallel import cpu_seconds, map_frames, stage_workers


def test_map_frames_matches_a_loop_in_order_from_a_closure():
    data = np.random.default_rng(0).normal(size=(7, 50))
    seen: list[float] = []

    def work(i: int) -> tuple[int, float, int]:
        return i, float(data[i] @ data[i]), os.getpid()

    out = map_frames(work, list(range(7)), workers=2, progress=seen.append)
    assert [(i, v) for i, v, _ in out] == [(i, float(data[i] @ data[i])) for i in range(7)]
    assert all(pid != os.getpid() for *_, pid in out)  # each ran in a worker
    assert seen == pytest.approx([(i + 1) / 7 for i in range(7)])
    assert [pid for *_, pid in map_frames(work, [0, 1], workers=1)] == [os.getpid()] * 2


def test_workers_cpu_time_is_counted():
    def spin(_: int) -> None:
        t0 = time.process_time()
        while time.process_time() - t0 < 0.3:
            pass

    own0, all0 = time.process_time(), cpu_seconds()
    map_frames(spin, [0, 1], workers=2)
    assert time.process_time() - own0 < 0.25  # the parent only waited
    assert cpu_seconds() - all0 >= 0.55  # the two workers' 0.3 s each


def test_an_error_in_a_worker_reaches_the_caller():
    def fail(i: int) -> int:
        if i == 2:
            raise ValueError("frame 2")
        return i

    with pytest.raises(ValueError, match="frame 2"):
        map_frames(fail, [0, 1, 2, 3], workers=2)
    assert map_frames(lambda i: i * 2, [1, 2], workers=2) == [2, 4]  # usable again


def test_stage_workers_from_the_setting_or_the_idle_cores(monkeypatch):
    assert stage_workers(Settings(stage_workers=3)) == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: {0, 1})
    monkeypatch.setattr(os, "getloadavg", lambda: (1.0, 1.0, 1.0))  # this job alone
    assert stage_workers(Settings(stage_workers=0)) == 2
    monkeypatch.setattr(os, "getloadavg", lambda: (7.5, 7.0, 6.0))  # a loaded box
    assert stage_workers(Settings(stage_workers=0)) == 1

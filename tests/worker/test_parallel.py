"""`worker.parallel.map_frames`: the same results in order as a loop, from a closure over
arrays the workers inherit, and the workers' CPU time counted in `cpu_seconds`;
`one_thread`: torch, OpenCV and numpy's OpenBLAS on one thread inside, restored after."""

from __future__ import annotations

import ctypes
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from doppel.settings import Settings
from worker.parallel import cpu_seconds, map_frames, one_thread, stage_workers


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


def _numpy_blas() -> ctypes.CDLL:
    """numpy's own OpenBLAS (numpy.libs), to read and set its thread count directly."""
    (lib,) = (Path(np.__file__).parent.parent / "numpy.libs").glob("libscipy_openblas64_*.so")
    return ctypes.CDLL(str(lib))


def _numpy_blas_threads() -> int:
    get = _numpy_blas().scipy_openblas_get_num_threads64_
    get.restype = ctypes.c_int
    return get()


def _counts() -> tuple[int, int, int]:
    return torch.get_num_threads(), cv2.getNumThreads(), _numpy_blas_threads()


def test_one_thread_holds_every_pool_to_one_and_restores_it():
    np.ones((64, 64)) @ np.ones((64, 64))  # numpy's OpenBLAS loaded and started
    before = _counts()
    torch.set_num_threads(2)
    cv2.setNumThreads(2)
    _numpy_blas().scipy_openblas_set_num_threads64_(2)  # as on two cores by default
    try:
        with one_thread():
            assert _counts() == (1, 1, 1)
            with one_thread():  # nested (the offsets' solve inside a frame's work)
                assert _counts() == (1, 1, 1)
            assert _counts() == (1, 1, 1)
        assert _counts() == (2, 2, 2)
        # a forked worker holds torch alone to one thread (`parallel._init`)
        assert [c[0] for c in map_frames(lambda _: _counts(), [0, 1], workers=2)] == [1, 1]
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])
        _numpy_blas().scipy_openblas_set_num_threads64_(before[2])

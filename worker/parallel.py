"""Per-frame work spread over worker processes, one per core.

The clothing stages fit, render and score each frame on its own (the frame refinement's
fits, the consensus shape's correspondences and translation polishes, the IoUs): work
that one Python process does on one core. `map_frames` runs such a function over its
arguments in forked worker processes. Forking shares the caller's arrays (the avatar,
the masks) with the workers without copying or pickling them: only each call's
argument and its result travel. The workers are started for one `map_frames` call and
joined before it returns, so their CPU time counts in the parent's
``resource.RUSAGE_CHILDREN`` (`cpu_seconds`).
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import resource
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from doppel.settings import Settings

A = TypeVar("A")
R = TypeVar("R")

_WORK: Callable[[Any], Any] | None = None  # the function of the `map_frames` call under way


def _init() -> None:
    """A forked worker's start: torch on one core (the workers are the parallelism).
    OpenCV's and OpenBLAS's pools are left as the fork left them: setting them in a forked
    child hung it on a lock the parent's threads held at the fork (the suite, after the
    tests before it had run those pools)."""
    torch = sys.modules.get("torch")  # not imported for work that does not use it
    if torch is not None:
        torch.set_num_threads(1)


# OpenBLAS's thread count functions, as each build names them: `{prefix}openblas_{get,
# set}_num_threads{suffix}` (numpy's 64-bit build "scipy_" and "64_", scipy's "scipy_",
# OpenCV's none)
_BLAS_NAMES = [(p, s) for p in ("scipy_", "") for s in ("64_", "")]
_BLAS: tuple[int, list[tuple[Callable[[], int], Callable[[int], None]]]] = (-1, [])


def _openblas_libs() -> list[tuple[Callable[[], int], Callable[[int], None]]]:
    """(get, set) thread count of each OpenBLAS this process has loaded (numpy, scipy and
    OpenCV each bring their own), found in /proc/self/maps; [] where there is none or no
    such file. Looked up again only after an import (reading the maps takes ~2 ms)."""
    global _BLAS
    if _BLAS[0] == len(sys.modules):
        return _BLAS[1]
    try:
        paths = sorted({ln.split()[-1] for ln in Path("/proc/self/maps").read_text()
                        .splitlines() if "openblas" in ln.rsplit("/", 1)[-1].lower()})
    except OSError:
        paths = []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for p, s in _BLAS_NAMES:
            get = getattr(lib, f"{p}openblas_get_num_threads{s}", None)
            put = getattr(lib, f"{p}openblas_set_num_threads{s}", None)
            if get is not None and put is not None:
                get.restype, get.argtypes = ctypes.c_int, []
                put.restype, put.argtypes = None, [ctypes.c_int]
                out.append((get, put))
                break
    _BLAS = (len(sys.modules), out)
    return out


def _pools() -> list[tuple[Callable[[], int], Callable[[int], None]]]:
    """(get, set) thread count of each thread pool this process has loaded: torch's,
    OpenCV's and each OpenBLAS's."""
    pools = []
    torch = sys.modules.get("torch")  # not imported for work that does not use it
    if torch is not None:
        pools.append((torch.get_num_threads, torch.set_num_threads))
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        pools.append((cv2.getNumThreads, cv2.setNumThreads))
    return pools + _openblas_libs()


@contextmanager
def one_thread() -> Iterator[None]:
    """torch, OpenCV and every loaded OpenBLAS (numpy's, scipy's, OpenCV's) on one thread
    inside the block, restored after. Per-frame work is many small torch and numpy calls;
    on more threads each call wakes the others, which then spin. torch: on the real GIF
    with torch on both cores the frame refinement took 36.7 s wall and 71 CPU s in this
    process, against 5.9 s and 5.9 CPU s on one thread (`doppel bench speed`, quiet 2-core
    box). OpenBLAS (numpy's, scipy's matrix products) then spun the second core: the same
    refinement from one saved state, torch on one thread, took 46.4 s wall and 31.8 CPU s
    with OpenBLAS's default threads against 10.1 and 6.6 with one (load ~4), the
    offsets equal bit for bit."""
    before = [(put, get()) for get, put in _pools()]
    for put, _ in before:
        put(1)
    try:
        yield
    finally:
        for put, n in before:
            put(n)


def _call(arg: Any) -> Any:
    assert _WORK is not None
    return _WORK(arg)


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its joined child processes."""
    own = time.process_time()
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own + ch.ru_utime + ch.ru_stime


def stage_workers(settings: Settings) -> int:
    """The worker processes `settings.stage_workers` asks for; 0: one per idle core of
    those this process may run on (`os.sched_getaffinity`): the cores less the
    one-minute load average, this process's own core counted idle, at least 1.

    On a box other jobs keep busy, workers gain nothing: Linux shares the cores between
    sessions (autogroups), not processes, so a job's processes together get its
    session's share. On the shared 2-core box (load 7-9, three other sessions busy) two
    workers took the 720p clip's consensus and refinement from 41.9 to 47.6 s wall and
    20.2 to 24.1 CPU s, the same answers: hence no workers while the box is loaded."""
    if settings.stage_workers:
        return settings.stage_workers
    cores = len(os.sched_getaffinity(0))
    return max(1, min(cores, int(cores - os.getloadavg()[0] + 1)))


def map_frames(fn: Callable[[A], R], args: Sequence[A], workers: int,
               progress: Callable[[float], None] | None = None) -> list[R]:
    """[fn(a) for a in args], in order, in `workers` forked processes (in this process
    when `workers` <= 1 or there is one argument: on one thread, `one_thread`; in a
    worker, torch on one thread, `_init`). fn may
    be a closure: the workers inherit it by the fork; each argument and result is
    pickled. progress: called with the share done after each result."""
    global _WORK
    n = len(args)
    if workers <= 1 or n < 2:
        out = []
        with one_thread():  # as each worker process runs (`_init`)
            for i, a in enumerate(args):
                out.append(fn(a))
                if progress:
                    progress((i + 1) / n)
        return out
    if _WORK is not None:
        raise RuntimeError("map_frames does not nest")
    _WORK = fn
    try:
        pool = mp.get_context("fork").Pool(min(workers, n), initializer=_init)
        try:
            out = []
            for i, r in enumerate(pool.imap(_call, args)):
                out.append(r)
                if progress:
                    progress((i + 1) / n)
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()  # reaped, so their CPU time counts in RUSAGE_CHILDREN
    finally:
        _WORK = None
    return out

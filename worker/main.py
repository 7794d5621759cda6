"""`doppel worker`: an RQ worker on the Doppel queue, with the lost-job reaper beside it.

Scale out by starting more of these, on any machine that reaches the same Redis and
object store; RQ hands each job to exactly one of them.
"""

from __future__ import annotations

import logging
import os
import socket
import uuid

from rq import Worker

from doppel import queue as q
from doppel.reaper import Reaper
from doppel.settings import Settings


def preload() -> None:
    """Import the heavy libraries once in the parent, so each forked job starts warm."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import cv2  # noqa: F401
    import mediapipe  # noqa: F401
    import torch  # noqa: F401


def work(settings: Settings, name: str | None = None, burst: bool = False) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    conn = q.connect(settings)
    recs = q.records(conn, settings)
    reaper = Reaper(recs, settings.reaper_s, grace_s=settings.heartbeat_ttl_s)
    reaper.start()
    preload()
    worker = Worker(
        [q.queue(conn, settings)],
        connection=conn,
        name=name or f"{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex[:6]}",
    )
    try:
        worker.work(with_scheduler=True, burst=burst, logging_level="INFO")
    finally:
        reaper.stop()

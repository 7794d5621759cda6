"""The job's heartbeat keeps beating while the job's process gets no time at all (a stage
holding the GIL on a loaded machine), and stops soon after that process is gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid

import redis

from doppel.records import Records

# the job process: a Heartbeat (beat every 0.5 s, 2 s lifetime) round a long sleep
JOB = textwrap.dedent("""
    import sys, time, redis
    from doppel.records import Records
    from worker.runner import Heartbeat
    recs = Records(redis.Redis.from_url(sys.argv[1]), 3600)
    with Heartbeat(recs, sys.argv[2], 0.5, 2):
        print("beating", flush=True)
        time.sleep(60)
""")


def test_the_beat_outlives_a_stalled_job_and_not_a_dead_one(redis_server):
    r = redis.Redis.from_url(redis_server.url)
    job_id = f"beat-{uuid.uuid4().hex}"
    key = Records.alive_key(job_id)
    proc = subprocess.Popen([sys.executable, "-c", JOB, redis_server.url, job_id],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "beating"
        os.kill(proc.pid, signal.SIGSTOP)  # the job's process gets no CPU for 3 s
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:  # longer than the 2 s lifetime: still alive
            assert r.exists(key), "the beat stopped with the stalled job"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)  # now the job's process is gone
        proc.wait(5)
        deadline = time.monotonic() + 5.0
        while r.exists(key) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not r.exists(key), "the beat outlived the job's process"
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)

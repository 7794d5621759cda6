"""Webhooks: when a job with ``options.webhook`` ends (succeeded, failed or cancelled, by
its worker, the API or the reaper), its JSON is POSTed to that URL, signed, retried with
backoff, and every attempt is recorded in the job (``webhook_deliveries``).

Signing: ``Doppel-Signature: v1=<hex HMAC-SHA256(secret, "<timestamp>." + body)>`` with
``Doppel-Timestamp: <unix seconds>`` (and ``Doppel-Delivery: <job id>.<attempt>``). The
secret is the job's key's own (made with the key, shown once by `doppel keys create`), or
the server-wide ``DOPPEL_WEBHOOK_SECRET`` for keys from ``DOPPEL_API_KEY_HASHES`` and when
keys are off. A receiver recomputes the HMAC over the raw body and refuses a timestamp
more than `REPLAY_WINDOW_S` from its clock (`verify` does both), and may drop a delivery
id it has seen.

Scheduling: the transition to a terminal state puts the job id in the sorted set
``doppel:webhooks`` (scored by when it is due) in the same Redis script that changes the
state (`doppel.records`), so no ending is missed. A `Sender` thread in every API process
and worker claims due entries (one claimant each, by ZREM), POSTs, records the attempt and
puts a failed one back due after ``webhook_backoff_s x 2^(attempt-1)`` until
``webhook_attempts`` attempts. A sender that dies between its claim and the record loses
that attempt (at most once per attempt).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import threading
import time
from collections.abc import Mapping
from datetime import UTC, datetime

import httpx
import redis

from api_schemas.jobs import Job
from doppel.records import WEBHOOKS as PENDING
from doppel.records import Records
from doppel.settings import Settings

log = logging.getLogger("doppel.webhooks")

# A receiver should refuse deliveries whose timestamp is further than this from its clock
# (seconds): a captured delivery cannot be replayed later.
REPLAY_WINDOW_S = 300
SIGNATURE = "Doppel-Signature"
TIMESTAMP = "Doppel-Timestamp"
DELIVERY = "Doppel-Delivery"


def signature(secret: str, timestamp: int, body: bytes) -> str:
    """Hex HMAC-SHA256 of ``"<timestamp>." + body`` under `secret`."""
    return hmac.new(secret.encode(), f"{timestamp}.".encode() + body,
                    hashlib.sha256).hexdigest()


def signed_headers(secret: str, body: bytes, delivery: str, now: float) -> dict[str, str]:
    ts = int(now)
    return {"Content-Type": "application/json", TIMESTAMP: str(ts), DELIVERY: delivery,
            SIGNATURE: f"v1={signature(secret, ts, body)}"}


def verify(secret: str, body: bytes, headers: Mapping[str, str], now: float,
           window_s: float = REPLAY_WINDOW_S) -> bool:
    """What a receiver checks: the signature over the raw body and a timestamp within
    `window_s` of `now` (unix seconds). `headers` with the names as sent."""
    try:
        ts = int(headers[TIMESTAMP])
        sig = headers[SIGNATURE].removeprefix("v1=")
    except (KeyError, ValueError):
        return False
    return abs(now - ts) <= window_s and hmac.compare_digest(sig, signature(secret, ts, body))


def job_body(rec: dict) -> bytes:
    """The job as the API shows it (`api_schemas.jobs.Job`: no owner, key or secret)."""
    return Job.model_validate({k: v for k, v in rec.items() if k in Job.model_fields}
                              ).model_dump_json().encode()


def deliver(recs: Records, job_id: str, settings: Settings, client: httpx.Client,
            now: float | None = None) -> bool | None:
    """One attempt at the job's webhook, recorded in its ``webhook_deliveries``; a failed
    attempt with attempts left is scheduled again. True when the receiver answered 2xx,
    False when not, None when there is nothing to deliver (job deleted, no webhook)."""
    rec = recs.get(job_id)
    url = (rec or {}).get("options", {}).get("webhook")
    if rec is None or not url:
        return None
    done = list(rec.get("webhook_deliveries") or [])
    attempt = len(done) + 1
    body = job_body(rec)
    t = time.time() if now is None else now
    headers = signed_headers(rec.get("webhook_secret") or "", body, f"{job_id}.{attempt}", t)
    status, error = None, None
    try:
        r = client.post(url, content=body, headers=headers, timeout=settings.webhook_timeout_s)
        status = r.status_code
        if not 200 <= status < 300:
            error = f"the receiver answered {status}"
    except httpx.HTTPError as e:
        error = f"{type(e).__name__}: {e}"[:300]
    done.append({"at": datetime.now(UTC).isoformat(), "attempt": attempt,
                 "status_code": status, "error": error})
    recs.update(job_id, force=True, webhook_deliveries=done)
    if error is not None and attempt < settings.webhook_attempts:
        due = time.time() + settings.webhook_backoff_s * 2 ** (attempt - 1)
        recs.r.zadd(PENDING, {job_id: due})
    return error is None


def claim_due(conn: redis.Redis, now: float) -> str | None:
    """A job id whose delivery is due, claimed for this caller alone; None when none is."""
    for raw in conn.zrangebyscore(PENDING, "-inf", now, start=0, num=10):
        if conn.zrem(PENDING, raw):
            return raw.decode()
    return None


class Sender(threading.Thread):
    """Delivers due webhooks every `settings.webhook_poll_s` until `stop()`."""

    def __init__(self, recs: Records, settings: Settings) -> None:
        super().__init__(daemon=True, name="doppel-webhooks")
        self.recs, self.settings = recs, settings
        self._stop_event = threading.Event()

    def run(self) -> None:
        with httpx.Client(follow_redirects=False) as client:
            while not self._stop_event.wait(self.settings.webhook_poll_s):
                try:
                    while (job_id := claim_due(self.recs.r, time.time())) is not None:
                        deliver(self.recs, job_id, self.settings, client)
                except redis.RedisError as e:
                    log.warning("webhooks: %s", e)

    def stop(self) -> None:
        self._stop_event.set()

"""Job records in Redis: the source of truth for a job's state, as the API shows it.

RQ moves the work; these records say where a job stands. Layout (prefix ``doppel:``):

- ``job:<id>``: the record, a hash of JSON-encoded fields (those of `api_schemas.jobs.Job`
  plus ``owner``, ``idempotency`` and ``inputs_bytes``).
- ``jobs:<owner>``: sorted set of the owner's job ids by creation time.
- ``running``: set of job ids in state running (the reaper looks at these).
- ``alive:<id>``: the running job's heartbeat, expiring after ``heartbeat_ttl_s``.
- ``cancel:<id>``: set when a cancel was asked for.
- ``idem:<sha256 of owner and key>``: ``<body digest> <job id>`` of an Idempotency-Key
  (hashed, so no owner or key, whatever it holds, can reach another's).
- ``usage:<owner>``: input bytes stored over the owner's live jobs.
- ``stage_seconds`` / ``stage_count``: hashes of stage wall time, for /metrics.
- ``webhooks``: sorted set of job ids whose webhook delivery is due, by due time.
"""

from __future__ import annotations

import hashlib
import json
from datetime import UTC, datetime
from typing import Any

import redis

from api_schemas.jobs import IN_FLIGHT_STATES, TERMINAL_STATES, JobState

P = "doppel:"
WEBHOOKS = P + "webhooks"  # job id -> when its webhook delivery is due (`doppel.webhooks`)

# Set the given fields unless the record is already terminal (then refused, unless
# ARGV[1] == "force"), or its state is not in the ARGV[2] list (space separated, empty:
# any). ARGV[3..] are field/value pairs, values JSON-encoded. Returns the new state or false.
# A job with a webhook that turns terminal here is put in KEYS[4] (`doppel.webhooks`), due
# now, atomically with its change of state.
_UPDATE = """
if redis.call('EXISTS', KEYS[1]) == 0 then return false end
local state = cjson.decode(redis.call('HGET', KEYS[1], 'state'))
local terminal = {succeeded=true, failed=true, cancelled=true}
if terminal[state] and ARGV[1] ~= 'force' then return false end
if ARGV[2] ~= '' then
  local ok = false
  for s in string.gmatch(ARGV[2], '%S+') do if s == state then ok = true end end
  if not ok then return false end
end
for i = 3, #ARGV, 2 do redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1]) end
local new = cjson.decode(redis.call('HGET', KEYS[1], 'state'))
if terminal[new] and not terminal[state] then
  local raw = redis.call('HGET', KEYS[1], 'options')
  local opts = raw and cjson.decode(raw) or nil
  if type(opts) == 'table' and type(opts['webhook']) == 'string' then
    redis.call('ZADD', KEYS[4], redis.call('TIME')[1], KEYS[3])
  end
end
if new == 'running' then redis.call('SADD', KEYS[2], KEYS[3])
else redis.call('SREM', KEYS[2], KEYS[3]) end
return new
"""


# Delete KEYS[1] if its value ends with " ARGV[1]" (the claim is still that job's).
_RELEASE = """
local v = redis.call('GET', KEYS[1])
if v and string.sub(v, -string.len(ARGV[1]) - 1) == ' ' .. ARGV[1] then
  return redis.call('DEL', KEYS[1])
end
return 0
"""


def idem_key(owner: str, key: str) -> str:
    """The Redis key of an owner's Idempotency-Key: a digest of both, unambiguously joined."""
    return P + "idem:" + hashlib.sha256(json.dumps([owner, key]).encode()).hexdigest()


def now_iso() -> str:
    return datetime.now(UTC).isoformat()


class Records:
    """Reads and writes job records; safe to share between threads."""

    def __init__(self, conn: redis.Redis, record_ttl_s: int) -> None:
        self.r = conn
        self.record_ttl_s = record_ttl_s
        self._update = conn.register_script(_UPDATE)
        self._release = conn.register_script(_RELEASE)

    # --- records ---------------------------------------------------------------
    def create(self, rec: dict[str, Any]) -> None:
        key = P + "job:" + rec["id"]
        pipe = self.r.pipeline()
        pipe.hset(key, mapping={k: json.dumps(v) for k, v in rec.items()})
        pipe.zadd(P + "jobs:" + rec["owner"], {rec["id"]: datetime.now(UTC).timestamp()})
        pipe.incrby(P + "usage:" + rec["owner"], int(rec.get("inputs_bytes", 0)))
        if rec.get("state") in TERMINAL_STATES and (rec.get("options") or {}).get("webhook"):
            pipe.zadd(WEBHOOKS, {rec["id"]: datetime.now(UTC).timestamp()})
        pipe.execute()

    def get(self, job_id: str) -> dict[str, Any] | None:
        raw = self.r.hgetall(P + "job:" + job_id)
        return {k.decode(): json.loads(v) for k, v in raw.items()} if raw else None

    def update(
        self,
        job_id: str,
        *,
        force: bool = False,
        expect: tuple[JobState, ...] | None = None,
        **patch: Any,
    ) -> dict[str, Any] | None:
        """Merge `patch` into the record. Refused (None) once the job is terminal unless
        `force`, or when its state is not one of `expect`."""
        patch["updated_at"] = now_iso()
        if isinstance(patch.get("state"), JobState):
            patch["state"] = str(patch["state"])
        args: list[str] = ["force" if force else "", " ".join(str(s) for s in expect or ())]
        for k, v in patch.items():
            args += [k, json.dumps(v)]
        new_state = self._update(keys=[P + "job:" + job_id, P + "running", job_id, WEBHOOKS],
                                 args=args)
        if not new_state:
            return None
        if new_state.decode() in TERMINAL_STATES:
            self.r.expire(P + "job:" + job_id, self.record_ttl_s)
        return self.get(job_id)

    def delete(self, job_id: str) -> None:
        rec = self.get(job_id)
        if rec is None:
            return
        pipe = self.r.pipeline()
        pipe.delete(P + "job:" + job_id, P + "alive:" + job_id, P + "cancel:" + job_id)
        pipe.zrem(P + "jobs:" + rec["owner"], job_id)
        pipe.srem(P + "running", job_id)
        pipe.decrby(P + "usage:" + rec["owner"], int(rec.get("inputs_bytes", 0)))
        if rec.get("idempotency"):
            pipe.delete(idem_key(rec["owner"], rec["idempotency"]))
        pipe.execute()

    def forget_inputs(self, job_id: str, warning: str) -> None:
        """After the storage sweeper removed a finished job's inputs: they no longer count
        against the owner's quota, and the job's warnings say so."""
        rec = self.get(job_id)
        if rec is None:
            return
        warnings = list(rec.get("warnings") or [])
        pipe = self.r.pipeline()
        pipe.decrby(P + "usage:" + rec["owner"], int(rec.get("inputs_bytes", 0)))
        pipe.hset(P + "job:" + job_id, mapping={
            "inputs_bytes": json.dumps(0),
            "warnings": json.dumps(warnings + [warning] if warning not in warnings
                                   else warnings)})
        pipe.execute()

    def page(self, owner: str, offset: int, limit: int) -> tuple[list[dict[str, Any]], int]:
        """The owner's jobs, newest first."""
        key = P + "jobs:" + owner
        total = int(self.r.zcard(key))
        ids = self.r.zrevrange(key, offset, offset + limit - 1)
        recs = [self.get(i.decode()) for i in ids]
        return [r for r in recs if r is not None], total

    def owner_ids(self, owner: str) -> list[str]:
        return [i.decode() for i in self.r.zrange(P + "jobs:" + owner, 0, -1)]

    def in_flight(self, owner: str) -> int:
        n = 0
        for job_id in self.owner_ids(owner):
            rec = self.get(job_id)
            if rec and rec["state"] in IN_FLIGHT_STATES:
                n += 1
        return n

    def usage_bytes(self, owner: str) -> int:
        return int(self.r.get(P + "usage:" + owner) or 0)

    def all_ids(self) -> list[str]:
        return [k.decode()[len(P + "job:") :] for k in self.r.scan_iter(P + "job:*")]

    def count_by_state(self) -> dict[str, int]:
        counts = {str(s): 0 for s in JobState}
        for job_id in self.all_ids():
            rec = self.get(job_id)
            if rec:
                counts[rec["state"]] = counts.get(rec["state"], 0) + 1
        return counts

    # --- idempotency ------------------------------------------------------------
    def idempotent_lookup(self, owner: str, key: str) -> tuple[str, str] | None:
        """(body digest, job id) remembered for this Idempotency-Key, if any."""
        raw = self.r.get(idem_key(owner, key))
        if not raw:
            return None
        digest, job_id = raw.decode().split(" ", 1)
        return digest, job_id

    def idempotent_claim(self, owner: str, key: str, digest: str, job_id: str, ttl: int) -> bool:
        """Remember the key; False when another request claimed it first."""
        return bool(self.r.set(idem_key(owner, key), f"{digest} {job_id}", nx=True, ex=ttl))

    def idempotent_release(self, owner: str, key: str, job_id: str) -> None:
        """Forget the key if it still names `job_id` (its request failed: a retry may
        claim it afresh)."""
        self._release(keys=[idem_key(owner, key)], args=[job_id])

    # --- liveness and cancel ------------------------------------------------------
    @staticmethod
    def alive_key(job_id: str) -> str:
        """The key a running job's heartbeat keeps alive (see `worker.beat`)."""
        return P + "alive:" + job_id

    def beat(self, job_id: str, ttl_s: int) -> None:
        self.r.set(self.alive_key(job_id), "1", ex=ttl_s)

    def alive(self, job_id: str) -> bool:
        return bool(self.r.exists(self.alive_key(job_id)))

    def redis_uptime_s(self) -> int:
        """Seconds since the Redis server started."""
        return int(self.r.info("server")["uptime_in_seconds"])

    def running_ids(self) -> list[str]:
        return [i.decode() for i in self.r.smembers(P + "running")]

    def request_cancel(self, job_id: str) -> None:
        self.r.set(P + "cancel:" + job_id, "1", ex=self.record_ttl_s)

    def cancel_requested(self, job_id: str) -> bool:
        return bool(self.r.exists(P + "cancel:" + job_id))

    # --- metrics -------------------------------------------------------------------
    def add_stage_time(self, stage: str, seconds: float) -> None:
        pipe = self.r.pipeline()
        pipe.hincrbyfloat(P + "stage_seconds", stage, seconds)
        pipe.hincrby(P + "stage_count", stage, 1)
        pipe.execute()

    def stage_times(self) -> dict[str, tuple[float, int]]:
        secs = {k.decode(): float(v) for k, v in self.r.hgetall(P + "stage_seconds").items()}
        cnt = {k.decode(): int(v) for k, v in self.r.hgetall(P + "stage_count").items()}
        return {k: (secs[k], cnt.get(k, 0)) for k in secs}

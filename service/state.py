"""What the API process holds: settings, the Redis connection, records, store, keys."""

from __future__ import annotations

from dataclasses import dataclass

import redis
from fastapi import Request

from api_schemas.errors import DoppelError, ErrorCode
from doppel.records import Records
from doppel.settings import Settings
from doppel.storage import Store
from service.keys import KeyRing, Principal


@dataclass
class AppState:
    settings: Settings
    conn: redis.Redis
    records: Records
    store: Store
    keys: KeyRing


# Both dependencies are async: a sync one costs every request a hop through the thread
# pool (measured with `doppel bench load`). Their Redis calls are sub-millisecond on a
# healthy Redis and bounded by the API's socket timeout (`doppel.queue.connect`) on a
# stalled one.
async def app_state(request: Request) -> AppState:
    return request.app.state.doppel


async def principal(request: Request) -> Principal:
    """The caller, from ``Authorization: Bearer <key>``; 401 when keys are required and
    none or a wrong one is given."""
    st = await app_state(request)
    auth = request.headers.get("authorization", "")
    token = auth[7:].strip() if auth.lower().startswith("bearer ") else None
    who = st.keys.resolve(token)
    if who is None:
        raise DoppelError(ErrorCode.unauthorized,
                          "a valid API key is required" if token else "no API key given",
                          'send "Authorization: Bearer <key>"; `doppel keys create` makes one')
    return who

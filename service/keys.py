"""API keys: bearer tokens, kept only as SHA-256 digests.

Keys come from two places: ``DOPPEL_API_KEY_HASHES`` (settings) and the Redis hash
``doppel:keys`` that `doppel keys create` writes. A job belongs to the key that made it
(its owner is the key's name); another key never sees it.

Whether keys are required is held for the life of the process: from start-up when
``DOPPEL_REQUIRE_KEYS`` is set or any key exists then, and from the first request that
sees a key otherwise. Once required, they stay required: a keyring that empties (an
embedded Redis restarted without persistence) answers 503, never opens the API.
"""

from __future__ import annotations

import hashlib
import json
import secrets
from dataclasses import dataclass

import redis

from api_schemas.errors import DoppelError, ErrorCode
from doppel.settings import Settings

KEYS = "doppel:keys"
ANONYMOUS = "local"


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token() -> str:
    return "dpl_" + secrets.token_urlsafe(32)


def new_webhook_secret() -> str:
    return "whsec_" + secrets.token_urlsafe(32)


@dataclass(frozen=True)
class Principal:
    """Who is calling. owner: the name jobs are filed under; limits: per-key overrides."""

    owner: str
    max_jobs_in_flight: int
    max_stored_upload_bytes: int
    webhook_secret: str = ""  # signs the webhooks of this principal's jobs ("": none)


class KeyRing:
    def __init__(self, conn: redis.Redis, settings: Settings, decide: bool = False) -> None:
        """decide: settle now (the API at start-up) whether keys are required; False for
        the CLI, which only manages keys."""
        self.r, self.settings = conn, settings
        self.required = settings.require_keys or bool(settings.api_key_hashes)
        if decide and not self.required:
            self.required = self.any_keys()

    def any_keys(self) -> bool:
        return bool(self.settings.api_key_hashes) or bool(self.r.hlen(KEYS))

    def create(self, name: str, max_jobs_in_flight: int | None = None,
               max_stored_upload_bytes: int | None = None) -> str:
        """A new key named `name`; returns the token (shown once, stored hashed)."""
        return self.create_with_secret(name, max_jobs_in_flight, max_stored_upload_bytes)[0]

    def create_with_secret(self, name: str, max_jobs_in_flight: int | None = None,
                           max_stored_upload_bytes: int | None = None) -> tuple[str, str]:
        """A new key named `name`; returns its token (stored hashed) and the secret that
        signs its jobs' webhooks (stored as it is: the server signs with it). Both are
        shown once."""
        if any(m["name"] == name for m in self.list()):
            raise ValueError(f"a key named {name!r} exists already")
        token, secret = new_token(), new_webhook_secret()
        meta = {"name": name, "max_jobs_in_flight": max_jobs_in_flight,
                "max_stored_upload_bytes": max_stored_upload_bytes, "webhook_secret": secret}
        self.r.hset(KEYS, hash_token(token), json.dumps(meta))
        return token, secret

    def list(self) -> list[dict]:
        out = [{k2: v2 for k2, v2 in json.loads(v).items() if k2 != "webhook_secret"}
               | {"hash": k.decode()[:12]} for k, v in self.r.hgetall(KEYS).items()]
        out += [{"name": f"key-{h[:8]}", "hash": h[:12], "source": "settings"}
                for h in self.settings.api_key_hashes]
        return out

    def revoke(self, name: str) -> bool:
        for k, v in self.r.hgetall(KEYS).items():
            if json.loads(v)["name"] == name:
                self.r.hdel(KEYS, k)
                return True
        return False

    def resolve(self, token: str | None) -> Principal | None:
        """The principal for a bearer token; None when it is not a key. While keys are not
        required (none has existed in this process's life: the loopback-only embedded
        default), everyone is the anonymous local owner. `DoppelError` unavailable (503)
        when keys are required but the keyring holds none; Redis errors pass through."""
        s = self.settings
        if not self.required:
            self.required = self.any_keys()  # a key made since: required from now on
        if not self.required:
            return Principal(ANONYMOUS, s.max_jobs_in_flight, s.max_stored_upload_bytes,
                             s.webhook_secret)
        h = hash_token(token) if token else None
        if h is not None and h in s.api_key_hashes:
            return Principal(f"key-{h[:8]}", s.max_jobs_in_flight, s.max_stored_upload_bytes,
                             s.webhook_secret)
        raw = self.r.hget(KEYS, h) if h is not None else None
        if raw is None:
            if not self.any_keys():
                raise DoppelError(ErrorCode.unavailable,
                                  "API keys are required but the keyring is empty",
                                  "the keyring in Redis was lost (a restart without "
                                  "persistence?): `doppel keys create` the keys again")
            return None
        meta = json.loads(raw)
        return Principal(
            meta["name"],
            meta.get("max_jobs_in_flight") or s.max_jobs_in_flight,
            meta.get("max_stored_upload_bytes") or s.max_stored_upload_bytes,
            meta.get("webhook_secret") or s.webhook_secret,
        )


def is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")

"""A key's webhook secret: made with it, shown once, signing only its own jobs."""

from __future__ import annotations

import redis

from doppel.settings import Settings
from service.keys import KeyRing, hash_token


def test_each_key_has_its_own_webhook_secret(redis_server):
    conn = redis.Redis.from_url(redis_server.url.rsplit("/", 1)[0] + "/6")
    conn.flushdb()
    settings = Settings(webhook_secret="whsec_server", api_key_hashes=[hash_token("dpl_s")])
    ring = KeyRing(conn, settings, decide=True)
    (ta, sa), (tb, sb) = ring.create_with_secret("a"), ring.create_with_secret("b")
    assert sa.startswith("whsec_") and sa != sb
    assert ring.resolve(ta).webhook_secret == sa and ring.resolve(tb).webhook_secret == sb
    assert ring.resolve("dpl_s").webhook_secret == "whsec_server"  # a settings key
    assert all("webhook_secret" not in k and sa not in str(k) for k in ring.list())
    conn.flushdb()

"""What a webhook receiver checks: the signature over the raw body, the replay window."""

from __future__ import annotations

from doppel.webhooks import REPLAY_WINDOW_S, signed_headers, verify


def test_verify_accepts_the_signed_body_and_refuses_changes_and_replays():
    body = b'{"id": "j1", "state": "succeeded"}'
    h = signed_headers("whsec_a", body, "j1.1", now=1_000_000.0)
    assert verify("whsec_a", body, h, now=1_000_010.0)
    assert not verify("whsec_b", body, h, now=1_000_010.0)  # another key's secret
    assert not verify("whsec_a", body.replace(b"succeeded", b"failed"), h, now=1_000_010.0)
    assert not verify("whsec_a", body, h, now=1_000_000.0 + REPLAY_WINDOW_S + 1)
    forged = h | {"Doppel-Timestamp": str(1_000_000 + REPLAY_WINDOW_S + 1)}
    assert not verify("whsec_a", body, forged, now=1_000_000.0 + REPLAY_WINDOW_S + 1)
    assert not verify("whsec_a", body, {}, now=1_000_000.0)

"""The whole service on the S3 backend (real SeaweedFS): downloads redirect to presigned
URLs."""

from __future__ import annotations

import hashlib
import json

import httpx
import pytest

from tests.helpers.jobs import QUICK
from tests.servers import wait_state

pytestmark = pytest.mark.real


def test_round_trip_on_s3_with_presigned_download(s3_api, clips):
    with httpx.Client(base_url=s3_api.url, timeout=60) as c:
        with open(clips["real"], "rb") as f:
            r = c.post("/v1/jobs", files={"files": ("turn.gif", f)},
                       data={"options": json.dumps(QUICK)})
        assert r.status_code == 202, r.text
        job = wait_state(c, r.json()["id"], {"succeeded"}, 120)
        arts = c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]
        meta = next(a for a in arts if a["name"] == "metrics.json")
        red = c.get(meta["url"])
        assert red.status_code == 307
        loc = red.headers["location"]
        assert loc.startswith("http://127.0.0.1:") and "X-Amz-Signature" in loc
        body = httpx.get(loc).content  # no API key, no S3 credentials: the URL is the key
        assert hashlib.sha256(body).hexdigest() == meta["sha256"]
        assert json.loads(body)["perception"]["detection_rate"] > 0.9
        # the input is in the bucket too, and DELETE removes everything
        assert c.get(f"/v1/jobs/{job['id']}/inputs/0").status_code == 307
        assert c.delete(f"/v1/jobs/{job['id']}").status_code == 204
        assert httpx.get(loc).status_code in (403, 404)

"""Photos around a person through the API: several image files are a monocular job, one
photo alone is not (that is an image job)."""

from __future__ import annotations

import cv2
import pytest

from tests.helpers.clips import gif_frames
from tests.servers import wait_state

pytestmark = pytest.mark.real


def test_several_photos_are_taken_and_judged_by_their_count(client, tmp_path):
    frames = gif_frames()
    photos = []
    for k in range(3):
        p = tmp_path / f"p{k}.jpg"
        cv2.imwrite(str(p), cv2.cvtColor(frames[k * 15], cv2.COLOR_RGB2BGR))
        photos.append(p)
    one = client.post("/v1/jobs", files=[("files", (photos[0].name, photos[0].read_bytes()))],
                      data={"options": '{"kind": "monocular"}'})
    assert one.status_code == 415 and "image job" in one.json()["error"]["hint"]
    r = client.post("/v1/jobs", files=[("files", (p.name, p.read_bytes())) for p in photos],
                    data={"options": '{"kind": "monocular"}'})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 60)
    assert job["error"]["code"] == "too_few_stills" and "3 photos" in job["error"]["message"]

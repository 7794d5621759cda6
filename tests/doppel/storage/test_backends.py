"""Both storage backends, the S3 one against a real SeaweedFS server."""

from __future__ import annotations

import hashlib
import time

import botocore.exceptions
import httpx
import pytest

from doppel.storage.local import LocalStore
from doppel.storage.s3 import S3Store


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return LocalStore(tmp_path / "store")
    sw = request.getfixturevalue("seaweed")
    return S3Store(endpoint_url=sw.endpoint, bucket=f"t{time.time_ns()}", region="us-east-1",
                   access_key=sw.ACCESS, secret_key=sw.SECRET)


def test_put_stat_get_list_delete(store, tmp_path):
    data = bytes(range(256)) * 9000  # 2.3 MB: more than one chunk
    src = tmp_path / "src.bin"
    src.write_bytes(data)
    info = store.put_file("jobs/a/inputs/00_x.mp4", src, "video/mp4")
    assert info.size == len(data) and info.sha256 == hashlib.sha256(data).hexdigest()
    store.put_bytes("jobs/a/artifacts/m.json", b"{}", "application/json")
    store.put_bytes("jobs/b/artifacts/m.json", b"[]", "application/json")
    st = store.stat("jobs/a/inputs/00_x.mp4")
    assert st is not None and st.media_type == "video/mp4" and st.sha256 == info.sha256
    assert store.stat("jobs/a/nope") is None
    dst = tmp_path / "dst.bin"
    store.get_file("jobs/a/inputs/00_x.mp4", dst)
    assert dst.read_bytes() == data
    assert store.read_bytes("jobs/a/artifacts/m.json") == b"{}"
    assert [o.key for o in store.list("jobs/a/")] == ["jobs/a/artifacts/m.json",
                                                      "jobs/a/inputs/00_x.mp4"]
    assert store.delete_prefix("jobs/a/") == 2
    assert store.list("jobs/a/") == [] and len(store.list("jobs/b/")) == 1
    with pytest.raises(KeyError):
        store.get_file("jobs/a/inputs/00_x.mp4", dst)
    store.ping()


def test_local_store_refuses_keys_outside_its_root(tmp_path):
    with pytest.raises(ValueError):
        LocalStore(tmp_path / "s").put_bytes("../escape", b"x", "text/plain")


def test_s3_presigned_url_downloads_then_expires(seaweed, tmp_path):
    s = S3Store(endpoint_url=seaweed.endpoint, bucket="presign", region="us-east-1",
                access_key=seaweed.ACCESS, secret_key=seaweed.SECRET)
    s.put_bytes("jobs/j/artifacts/avatar.glb", b"glTF-bytes", "model/gltf-binary")
    url = s.presigned_url("jobs/j/artifacts/avatar.glb", 2, filename="avatar.glb")
    r = httpx.get(url)
    assert r.status_code == 200 and r.content == b"glTF-bytes"
    assert "avatar.glb" in r.headers["content-disposition"]
    tampered = url.replace("avatar.glb", "avatar.glc", 1)
    assert httpx.get(tampered).status_code in (403, 404)
    time.sleep(3.5)
    assert httpx.get(url).status_code == 403


def test_s3_rejects_a_wrong_secret(seaweed):
    s = S3Store(endpoint_url=seaweed.endpoint, bucket="wrong", region="us-east-1",
                access_key=seaweed.ACCESS, secret_key="not-the-secret")
    with pytest.raises(botocore.exceptions.ClientError):
        s.ping()


def test_s3_presigns_for_the_public_endpoint(seaweed):
    s = S3Store(endpoint_url=seaweed.endpoint, bucket="pub", region="us-east-1",
                access_key=seaweed.ACCESS, secret_key=seaweed.SECRET,
                public_endpoint_url="https://files.example.com")
    url = s.presigned_url("jobs/j/artifacts/a.glb", 60)
    assert url.startswith("https://files.example.com/pub/jobs/j/artifacts/a.glb?")

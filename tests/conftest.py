"""Session fixtures: a real Redis, a real SeaweedFS, the API and RQ workers as child
processes, and the clips the tests upload (real footage from ../shared, and files made
here for the bad cases)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from doppel.redis_server import EmbeddedRedis
from tests.helpers.clips import (
    SELF_ROTATION,
    SINGLE_PERSON_3DPW,
    WALK,
    gif_frames,
    write_video,
)
from tests.helpers.stacks import stack_env
from tests.servers import REAL, Api, SeaweedS3, Worker


def pytest_collection_modifyitems(config, items):
    if not SELF_ROTATION.exists():
        skip = pytest.mark.skip(reason=f"real footage not found at {REAL}")
        for item in items:
            if "real" in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("doppel")


@pytest.fixture(scope="session")
def redis_server(root):
    with EmbeddedRedis(data_dir=root / "redis") as r:
        yield r


@pytest.fixture(scope="session")
def seaweed(root):
    s = SeaweedS3(root / "seaweed").start()
    yield s
    s.stop()


@pytest.fixture(scope="session")
def local_env(root, redis_server) -> dict[str, str]:
    return stack_env(root, "local", redis_server.url)


@pytest.fixture(scope="session")
def api(root, local_env):
    a = Api(local_env, root / "api.log").start()
    yield a
    a.stop()


@pytest.fixture(scope="session")
def worker(root, local_env, api):
    w = Worker(local_env, root / "worker.log", "w-main").start()
    yield w
    w.stop()


@pytest.fixture()
def client(api, worker):
    with httpx.Client(base_url=api.url, timeout=60) as c:
        yield c


@pytest.fixture(scope="session")
def s3_env(root, redis_server, seaweed) -> dict[str, str]:
    env = stack_env(root, "s3", redis_server.url.rsplit("/", 1)[0] + "/1")
    return env | seaweed.env("doppel-test")


@pytest.fixture(scope="session")
def s3_api(root, s3_env):
    a = Api(s3_env, root / "api-s3.log").start()
    w = Worker(s3_env, root / "worker-s3.log", "w-s3").start()
    yield a
    w.stop()
    a.stop()


# --- clips -------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def clips(root) -> dict[str, Path]:
    """Files to upload: the real clip, a long one (for cancel and kill), and bad ones."""
    d = root / "clips"
    d.mkdir()
    out = {"real": SELF_ROTATION, "walk": WALK, "3dpw": SINGLE_PERSON_3DPW}
    frames = gif_frames() if SELF_ROTATION.exists() else []
    if frames:
        # 14 turns of the real clip at 512 px: ~25 s of perception, time to cancel or kill
        out["long"] = write_video(d / "long.mp4", (frames + frames[::-1]) * 7)
        data = write_video(d / "good.mp4", frames[:40]).read_bytes()
        (d / "truncated.mp4").write_bytes(data[: len(data) // 2])
        out["truncated"] = d / "truncated.mp4"
        ok, png = cv2.imencode(".png", cv2.cvtColor(frames[0], cv2.COLOR_RGB2BGR))
        (d / "png.mp4").write_bytes(png.tobytes())
        out["png_as_mp4"] = d / "png.mp4"
        out["small"] = write_video(d / "small.mp4", frames[:40])  # 1.3 s: a quick real job
        out["too_short"] = write_video(d / "too_short.mp4", frames[:12])  # 0.4 s
    (d / "empty.mp4").write_bytes(b"")
    out["empty"] = d / "empty.mp4"
    # a sharp scene without a person: a tiled wall, a floor and a box sliding across
    rng = np.random.default_rng(0)
    wall = np.zeros((384, 512, 3), np.uint8)
    wall[:] = (200, 190, 170)
    for y in range(0, 260, 24):
        for x in range(-(y // 24 % 2) * 24, 512, 48):
            shade = int(rng.integers(150, 230))
            cv2.rectangle(wall, (x + 2, y + 2), (x + 45, y + 21), (shade, shade - 20, shade - 40),
                          -1)
    wall[260:] = (90, 60, 40)
    empty = []
    for i in range(45):
        f = wall.copy()
        cv2.rectangle(f, (60 + i * 4, 220), (160 + i * 4, 320), (40, 120, 200), -1)
        empty.append(f)
    out["no_person"] = write_video(d / "no_person.mp4", empty)
    (d / "options.json").write_text(json.dumps({"kind": "monocular"}))
    return out

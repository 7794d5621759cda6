"""The synchronisation stage on the real Pose2Sim capture: cam03 runs a little late, and
the window's detections refine the rig's cameras, and the perception stage takes the
sampled frames' detections from it instead of detecting again."""

from __future__ import annotations

import numpy as np
import pytest

from api_schemas.jobs import MultiviewOptions
from doppel.settings import Settings
from tests.helpers.reporters import Quiet
from tests.servers import REAL
from worker.context import JobContext
from worker.stages.multiview import ingest, perception, synchronize
from worker.stages.multiview.state import MultiviewState

CAPTURE = REAL / "multiview_pose2sim" / "Demo_SinglePerson"


@pytest.mark.real
def test_the_late_view_of_the_real_capture_is_shifted(tmp_path):
    inputs = [CAPTURE / "calibration" / "Calib.qca.txt",
              *sorted((CAPTURE / "videos").glob("cam*.mp4"))]
    opts = MultiviewOptions(max_frames=4, synchronize=True)
    ctx = JobContext("t", opts, inputs, tmp_path / "work", Settings(), Quiet(),
                     plan=[("ingest", 1.0), ("synchronization", 1.0), ("perception", 1.0)])
    ctx.workdir.mkdir(parents=True)
    ctx.begin_stage(0)
    ingested = ingest.run(ctx, MultiviewState(opts))
    before = [f.indices.tolist() for f in ingested.views.frames]
    ctx.begin_stage(1)
    synced = synchronize.run(ctx, ingested)
    m = ctx.metrics["synchronization"]
    # measured over the whole 100 frames: cam03 3 frames late (2 with MediaPipe's temporal
    # filters on, which lag), the others in step; the bystander behind cam02 is not taken
    # for the person
    assert m["offsets_frames"] == {"cam01": 0, "cam02": 0, "cam03": 3, "cam04": 0}
    assert m["applied"] and m["disagreement_px_after"] < m["disagreement_px_before"]
    assert m["frames_of_another_person"]["cam02"] > 0
    after = [f.indices.tolist() for f in synced.views.frames]
    assert after[0] == before[0] and after[2] == [i + 3 for i in before[0]]
    # the rig's bundle adjustment, on the window's frames but the sampled ones (measured
    # with 6 sampled frames: 14.2 -> 9.9 px on the held-back frames)
    cr = m["camera_refinement"]
    assert cr["applied"] and cr["sampled_frames_left_out"], cr
    assert cr["disagreement_px_after"] < 0.8 * cr["disagreement_px_before"], cr
    assert cr["moves"]["cam01"]["rotation_deg"] == 0  # the first view holds the world
    moved = [not np.allclose(a.K, b.K) for a, b in zip(synced.views.cameras,
                                                         ingested.views.cameras, strict=True)]
    assert all(moved) and synced.views.records[2]["refined"] == cr["moves"]["cam03"]
    assert all(len(f.images) == len(before[0]) for f in synced.views.frames)
    assert synced.video_frames is synced.views.frames[0]  # the overlay's video follows
    assert any("not synchronised" in w for w in ctx.warnings)
    # the sampled frames' detections (cam03's 3 frames on) go on to the perception stage
    assert m["detections_reused"] == dict.fromkeys(m["offsets_frames"], True)
    kept = synced.window_detections
    assert [len(p.found) for p in kept] == [len(before[0])] * 4
    assert all(p.found.any() and p.masks.shape[1:] == f.images[0].shape[:2]
               for p, f in zip(kept, synced.views.frames, strict=True))
    ctx.begin_stage(2)
    seen = perception.run(ctx, synced)
    assert ctx.metrics["perception"]["views_from_synchronization"] == list(m["offsets_frames"])
    assert all(a is b for a, b in zip(seen.detections.per_view, kept, strict=True))
    assert seen.window_detections is None  # not carried on to the later stages

"""The synchronisation stage on the real Pose2Sim capture: cam03 runs a little late."""

from __future__ import annotations

import pytest

from api_schemas.jobs import MultiviewOptions
from doppel.settings import Settings
from tests.servers import REAL
from tests.worker.stages.test_multiview_ingest import Quiet
from worker.context import JobContext
from worker.stages import multiview_ingest, synchronize

CAPTURE = REAL / "multiview_pose2sim" / "Demo_SinglePerson"


@pytest.mark.real
def test_the_late_view_of_the_real_capture_is_shifted(tmp_path):
    inputs = [CAPTURE / "calibration" / "Calib.qca.txt",
              *sorted((CAPTURE / "videos").glob("cam*.mp4"))]
    ctx = JobContext("t", MultiviewOptions(max_frames=4, synchronize=True), inputs,
                     tmp_path / "work", Settings(), Quiet())
    ctx.workdir.mkdir(parents=True)
    ctx._stage_weights = [("ingest", 1.0), ("synchronization", 1.0)]
    ctx.begin_stage(0)
    multiview_ingest.run(ctx)
    before = [f.indices.tolist() for f in ctx.data["view_frames"]]
    ctx.begin_stage(1)
    synchronize.run(ctx)
    m = ctx.metrics["synchronization"]
    # measured over the whole 100 frames: cam03 2 frames late, the others in step; the
    # bystander behind cam02 is not taken for the person
    assert m["offsets_frames"] == {"cam01": 0, "cam02": 0, "cam03": 2, "cam04": 0}
    assert m["applied"] and m["disagreement_px_after"] < m["disagreement_px_before"]
    assert m["frames_of_another_person"]["cam02"] > 0
    after = [f.indices.tolist() for f in ctx.data["view_frames"]]
    assert after[0] == before[0] and after[2] == [i + 2 for i in before[0]]
    assert all(len(f.images) == len(before[0]) for f in ctx.data["view_frames"])
    assert ctx.data["frames"] is ctx.data["view_frames"][0]
    assert any("not synchronised" in w for w in ctx.warnings)

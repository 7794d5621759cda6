"""The speed benchmark's looped 720p clip."""

from pathlib import Path

import pytest

from doppel import media
from doppel.footage import SELF_ROTATION, find_real
from worker.bench.speed import looped_clip


@pytest.mark.skipif(find_real(SELF_ROTATION) is None, reason="real footage not present")
def test_looped_clip_is_720p_for_the_asked_length(tmp_path: Path):
    src = find_real(SELF_ROTATION)
    out = looped_clip(src, tmp_path / "looped.mp4", seconds=2.5)  # the GIF lasts 1.6 s
    info = media.probe_video(out)
    assert (info.width, info.height) == (1280, 720)
    assert info.duration_s == pytest.approx(2.5, abs=0.05)
    frames = media.read_frames(out, media.sniff(out), max_frames=8, max_side=1280)
    # the person's picture sits in the middle, grey bars at the sides
    img = frames.images[0]
    assert abs(int(img[360, 20].mean()) - 127) <= 3
    assert img[:, 400:880].std() > 20


def test_cpu_table_puts_each_stages_cpu_seconds_in_place_of_its_wall():
    from worker.bench.speed import cpu_rows
    from worker.bench.suite import timing_table

    run = {"stages_s": {"ingest": 4.0, "body fit": 90.0}, "runtime_s": 94.0,
           "stages_cpu_s": {"ingest": 0.5, "body fit": 25.25}, "video_s": 1.6,
           "peak_rss_mb": 800.0}
    ((label, row),) = cpu_rows([("gif", run)])
    assert label == "gif" and row["stages_s"] == {"ingest": 0.5, "body fit": 25.25}
    assert row["runtime_s"] == pytest.approx(25.75)
    table = timing_table([(label, row)])
    assert "| 0.5 " in table and "| 25.8 " in table and "| 90.0 " not in table

"""The bench's single-image case: a rendered photo through the image pipeline with the
shipped implicit weights, scored against its true clothed surface beside the naked fitted
body under both alignments (seed 000's strict one and seed 001's ICP), with the diagnostic
rows that need the true body; the implicit mesh is one closed piece, wound outwards, with
every limb of the body. Few surface samples and ICP points keep it quick."""

from __future__ import annotations

import json

import numpy as np

from doppel.settings import Settings
from worker.bench.generate import generate
from worker.bench.image import method_means, run_image_case
from worker.implicit.net import WEIGHTS

# The first photo of the small preset (seed 0) measured on this shared 2-core box with the
# shipped weights (before the body core): P2S 36.8 mm for the naked fitted body, 27.9 mm
# for the implicit surface (Chamfer 28.9 / 27.3 mm; after seed 001's ICP 19.2 / 14.9 mm
# P2S); the ceiling is about 1.6 x the body's. Session 8 (5000 samples, ICP on 1000 points):
# the true naked body 1.3 mm, the implicit surface around the true body 6.5 mm.
P2S_CEILING_MM = 60.0
# Session 9, the one-photo body fit (`worker.stages.image.bodyfit.PHOTO`), as this test runs
# (2000 samples, ICP on 500 points): the fit's PA-MPJPE 13.7 mm (22.7 with the video's
# schedule), the implicit surface 10.8 mm P2S after ICP (14.8 before, 5000 / 1000).
PA_MPJPE_CEILING_MM = 18.0
IMPLICIT_ICP_CEILING_MM = 13.0


def test_a_rendered_photo_scored_for_the_implicit_method(tmp_path):
    assert WEIGHTS.is_file() and WEIGHTS.stat().st_size < 300_000
    generate(tmp_path / "cases", "small", cases=("single_images",))
    case = tmp_path / "cases" / "single_images"
    info = json.loads((case / "case.json").read_text())
    info["clips"] = info["clips"][:1]
    rows = run_image_case(case, info, tmp_path / "out", Settings(), methods=("implicit",),
                          surface_samples=2000, icp_points=500, until="clothed shape",
                          oracle=True)
    assert [r["method"] for r in rows] == ["fitted body", "true naked body",
                                           "implicit on the true body", "implicit"], rows
    body, true_body, imp_true, imp = rows
    for r in rows:
        assert 0 < r["p2s_mm"] < P2S_CEILING_MM and 0 < r["chamfer_mm"] < P2S_CEILING_MM
        assert 0.5 < r["normal_consistency"] <= 1
        # ICP under rotation too starts where the strict alignment ends: no worse
        assert 0 < r["p2s_mm_icp"] <= r["p2s_mm"] + 1.0
    # every limb kept, the hands too (the body's core holds them, the hands' from a
    # shallower depth)
    assert imp["limbs_missing"] == 0, imp["limb_coverage"]
    assert imp["components"] == 1
    assert body["pa_mpjpe_mm"] < PA_MPJPE_CEILING_MM
    assert imp["p2s_mm_icp"] < IMPLICIT_ICP_CEILING_MM
    assert imp["p2s_mm"] < body["p2s_mm"]  # the clothed surface is nearer the truth
    # the diagnostic rows: the true body is nearer the clothed truth than the fit, and the
    # network does better around it than around the fit
    assert true_body["p2s_mm"] < body["p2s_mm"] and imp_true["p2s_mm"] < imp["p2s_mm"]
    metrics = json.loads((tmp_path / "out" / "image_00" / "implicit" / "metrics.json")
                         .read_text())
    cs = metrics["clothed_shape"]
    assert cs["method"] == "implicit" and cs["volume_m3"] > 0.03  # closed, wound outwards
    assert cs["dropped_faces"] < 0.05 * cs["faces"] and cs["iou"] > 0.7
    means = method_means(rows, "single_images")
    assert [m["photos"] for m in means] == [1, 1, 1, 1]
    assert np.isfinite(means[3]["p2s_mm"])

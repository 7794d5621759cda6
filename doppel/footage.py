"""Finding the real footage that lies beside a checkout (../shared/data/real), which the
demo, the tests and the benchmark use when it is there. Footage never ships in the repo."""

from __future__ import annotations

from pathlib import Path

REAL_ROOT = Path("shared/data/real")
SELF_ROTATION = "self_rotation_iper/input.gif"
WALK = "walk_sports2d/demo.mp4"
SINGLE_PERSON_3DPW = "clips_3dpw/single_person_demo.mp4"


def find_real(rel: str) -> Path | None:
    """shared/data/real/<rel>, searched upwards from the working directory and from this
    checkout; None when it is not there."""
    here = Path(__file__).resolve().parents[1]
    for base in [Path.cwd(), *Path.cwd().parents, here, *here.parents]:
        cand = base / REAL_ROOT / rel
        if cand.is_file():
            return cand
    return None

"""The multi_person pipeline (one video of several people, after seed 003), a module a
stage, in order: ingest (the monocular one) -> perception (everyone, tracked) -> bodyfit
(everyone in one camera, on one floor) -> instances (occlusion-aware masks) -> shape
(each person's consensus shape) -> texture -> export (person_<k>.glb, scene.glb); what
they hand each other is `MultiPersonState`."""

from worker.stages.multi_person import (
    bodyfit,
    export,
    ingest,
    instances,
    perception,
    shape,
    texture,
)
from worker.stages.multi_person.state import MultiPersonState

__all__ = ["MultiPersonState", "bodyfit", "export", "ingest", "instances", "perception",
           "shape", "texture"]

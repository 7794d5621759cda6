"""The job kinds and the stages each runs: what the API, the web form and the worker agree
on. The worker maps every stage named here to its code (`worker.pipeline`); a kind with
no stages here is not built yet and the API refuses it (``kind_not_available``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class JobKind(StrEnum):
    """What the upload is and so which pipeline runs."""

    monocular = "monocular"  # one video of one person
    multiview = "multiview"  # synchronized calibrated views
    parts = "parts"  # separate body, head and hand videos
    multi_person = "multi_person"  # one video of several people
    image = "image"  # one photo


@dataclass(frozen=True)
class StageSpec:
    """name: the stage as a job's status shows it (and as ``options.until`` names it);
    switch: the boolean option that turns the stage off, if any."""

    name: str
    switch: str | None = None


STAGES: dict[JobKind, tuple[StageSpec, ...]] = {
    JobKind.monocular: (
        StageSpec("ingest"),
        StageSpec("perception"),
        StageSpec("body fit"),
        StageSpec("consensus shape", switch="consensus_shape"),
        StageSpec("frame refinement", switch="frame_refinement"),
        StageSpec("wrinkles", switch="wrinkles"),
        StageSpec("texture"),
        StageSpec("export"),
    ),
    JobKind.multiview: (
        StageSpec("ingest"),
        StageSpec("synchronization", switch="synchronize"),
        StageSpec("perception"),
        StageSpec("triangulation"),
        StageSpec("body fit"),
        StageSpec("deformation", switch="deformation"),
        StageSpec("texture"),
        StageSpec("export"),
    ),
    JobKind.parts: (
        StageSpec("ingest"),
        StageSpec("perception"),
        StageSpec("body fit"),
        StageSpec("consensus shape", switch="consensus_shape"),
        StageSpec("frame refinement", switch="frame_refinement"),
        StageSpec("head fit"),
        StageSpec("hand fit"),
        StageSpec("fusion"),
        StageSpec("texture"),
        StageSpec("export"),
    ),
    JobKind.multi_person: (
        StageSpec("ingest"),
        StageSpec("perception"),
        StageSpec("body fit"),
        StageSpec("instance masks"),
        StageSpec("consensus shape", switch="consensus_shape"),
        StageSpec("texture"),
        StageSpec("export"),
    ),
    JobKind.image: (
        StageSpec("ingest"),
        StageSpec("perception"),
        StageSpec("body fit"),
        StageSpec("clothed shape", switch="clothed_shape"),
        StageSpec("texture"),
        StageSpec("export"),
    ),
}

AVAILABLE_KINDS = frozenset(STAGES)


def stages_that_run(kind: str, options: Mapping[str, Any]) -> list[str]:
    """Names of the stages a `kind` job with these option values runs, in order (a stage
    whose switch is False is left out; ``until`` is not applied). options: field values,
    missing switches count as on."""
    return [s.name for s in STAGES.get(JobKind(kind), ())
            if s.switch is None or bool(options.get(s.switch, True))]

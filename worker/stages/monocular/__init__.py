"""The monocular pipeline (one video of one person), a module a stage, in order:
ingest -> perception -> bodyfit -> shape (consensus shape) -> refine (frame refinement)
-> wrinkles (off by default) -> texture -> export (`worker.stages.export`, shared by the
kinds); what they hand each other is `MonocularState`."""

from worker.stages import export
from worker.stages.monocular import (
    bodyfit,
    ingest,
    perception,
    refine,
    shape,
    texture,
    wrinkles,
)
from worker.stages.monocular.state import MonocularState

__all__ = ["MonocularState", "bodyfit", "export", "ingest", "perception", "refine", "shape",
           "texture", "wrinkles"]

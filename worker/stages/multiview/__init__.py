"""The multi-view pipeline (synchronised, calibrated views), a module a stage, in order:
ingest -> synchronize (opt-in) -> perception -> triangulate -> bodyfit -> deform -> texture
-> export (`worker.stages.export`, shared by the kinds); what they hand each other is
`MultiviewState`."""

from worker.stages import export
from worker.stages.multiview import (
    bodyfit,
    deform,
    ingest,
    perception,
    synchronize,
    texture,
    triangulate,
)
from worker.stages.multiview.state import MultiviewState

__all__ = ["MultiviewState", "bodyfit", "deform", "export", "ingest", "perception",
           "synchronize", "texture", "triangulate"]

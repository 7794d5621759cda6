"""The parts pipeline (a body video plus head and hand close-ups, seed 004), a module a
stage, in order: ingest -> perception -> body (the monocular body fit, consensus shape and
frame refinement on the body video) -> headfit -> handfit -> fusion -> texture -> export
(`worker.stages.export`, shared by the kinds); what they hand each other is `PartsState`."""

from worker.stages import export
from worker.stages.parts import body, fusion, handfit, headfit, ingest, perception, texture
from worker.stages.parts.state import PartsState

__all__ = ["PartsState", "body", "export", "fusion", "handfit", "headfit", "ingest", "perception",
           "texture"]

"""The image pipeline (one photo of one person), a module a stage, in order:
ingest -> perception -> bodyfit -> shape (clothed shape) -> texture -> export
(`worker.stages.export`, shared by the kinds); what they hand each other is `ImageState`."""

from worker.stages import export
from worker.stages.image import bodyfit, ingest, perception, shape, texture
from worker.stages.image.state import ImageState

__all__ = ["ImageState", "bodyfit", "export", "ingest", "perception", "shape", "texture"]

"""Ingest: the one-video stage the monocular job runs too (`worker.stages.monocular.ingest`,
typed on any state with ``options.max_frames`` and ``frames``): probe the upload, decode
and sample its frames, refuse what cannot work.

Returns the state with ``frames``.
"""

from __future__ import annotations

from worker.stages.monocular.ingest import run

__all__ = ["run"]

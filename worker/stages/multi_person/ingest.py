"""Ingest: the monocular job's (`worker.stages.monocular.ingest`): probe the upload,
decode and sample its frames, refuse what cannot work. It reads ``options`` and sets
``frames``, which `MultiPersonState` has too.

Returns the state with ``frames``.
"""

from __future__ import annotations

from worker.stages.monocular.ingest import run

__all__ = ["run"]

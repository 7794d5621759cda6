"""Object storage: one interface, a local-directory backend and an S3 backend.

Keys are POSIX-like paths; each job keeps everything under ``jobs/<job id>/``:
``inputs/`` (the uploads, kept while the job can run; `doppel.sweeper` says how long
after), ``work/`` (intermediate files) and ``artifacts/`` (results).
"""

from __future__ import annotations

from doppel.settings import Settings
from doppel.storage.base import ObjectInfo, Store, artifact_key, input_key, job_prefix


def open_store(settings: Settings) -> Store:
    """The store the settings name."""
    if settings.storage_backend == "local":
        from doppel.storage.local import LocalStore

        return LocalStore(settings.storage_dir)
    if settings.storage_backend == "s3":
        from doppel.storage.s3 import S3Store

        return S3Store(
            endpoint_url=settings.s3_endpoint_url or None,
            public_endpoint_url=settings.s3_public_endpoint_url or None,
            bucket=settings.s3_bucket,
            region=settings.s3_region,
            access_key=settings.s3_access_key or None,
            secret_key=settings.s3_secret_key or None,
        )
    raise ValueError(f"unknown storage backend {settings.storage_backend!r} (local or s3)")


__all__ = ["ObjectInfo", "Store", "artifact_key", "input_key", "job_prefix", "open_store"]

"""The storage interface every backend implements."""

from __future__ import annotations

import abc
import hashlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

CHUNK = 1024 * 1024


def job_prefix(job_id: str) -> str:
    """The key prefix under which all of one job's objects live."""
    return f"jobs/{job_id}/"


def input_key(job_id: str, index: int, name: str) -> str:
    """The key of the job's `index`-th uploaded file (its name kept for people)."""
    return f"{job_prefix(job_id)}inputs/{index:02d}_{name}"


def artifact_key(job_id: str, name: str) -> str:
    return f"{job_prefix(job_id)}artifacts/{name}"


@dataclass(frozen=True)
class ObjectInfo:
    """key: full key; size: bytes; sha256: hex digest of the content."""

    key: str
    size: int
    sha256: str
    media_type: str


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


class Store(abc.ABC):
    """A flat key/value store of files with media types and content digests."""

    @abc.abstractmethod
    def put_file(self, key: str, path: Path, media_type: str) -> ObjectInfo:
        """Store the local file at `path` under `key` (streamed, never read whole)."""

    def put_bytes(self, key: str, data: bytes, media_type: str) -> ObjectInfo:
        import tempfile

        with tempfile.NamedTemporaryFile(delete=False) as f:
            f.write(data)
        try:
            return self.put_file(key, Path(f.name), media_type)
        finally:
            Path(f.name).unlink(missing_ok=True)

    @abc.abstractmethod
    def get_file(self, key: str, path: Path) -> None:
        """Copy the object under `key` to the local file `path`."""

    @abc.abstractmethod
    def iter_bytes(self, key: str) -> Iterator[bytes]:
        """The object's content in chunks. Raises KeyError when it does not exist."""

    @abc.abstractmethod
    def stat(self, key: str) -> ObjectInfo | None:
        """The object's info, or None when there is no such object."""

    @abc.abstractmethod
    def list(self, prefix: str) -> list[ObjectInfo]:
        """All objects whose key starts with `prefix`, sorted by key."""

    @abc.abstractmethod
    def modified(self, prefix: str) -> dict[str, float]:
        """Key -> last-modified time (Unix seconds) of every object under `prefix`; one
        listing, no per-object request (what the storage sweeper walks)."""

    @abc.abstractmethod
    def delete_prefix(self, prefix: str) -> int:
        """Remove every object under `prefix`; returns how many were removed."""

    @abc.abstractmethod
    def ping(self) -> None:
        """Raise when the store cannot be reached."""

    def presigned_url(self, key: str, expires_s: int, filename: str | None = None) -> str | None:
        """A time-limited URL that downloads the object without credentials, if the backend
        has such URLs (S3), else None (the API streams the object itself)."""
        return None

    def read_bytes(self, key: str) -> bytes:
        return b"".join(self.iter_bytes(key))


def stream_copy(src: BinaryIO, dst: BinaryIO) -> tuple[int, str]:
    """Copy in chunks; returns (bytes, sha256 hex)."""
    h = hashlib.sha256()
    n = 0
    for chunk in iter(lambda: src.read(CHUNK), b""):
        h.update(chunk)
        dst.write(chunk)
        n += len(chunk)
    return n, h.hexdigest()

"""The local-directory store: the embedded default."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from doppel.storage.base import CHUNK, ObjectInfo, Store, stream_copy


class LocalStore(Store):
    """Objects are files under `root`; each has a sidecar ``.meta.json`` with its media
    type and digest (written last, so an object without one is incomplete)."""

    META = ".meta.json"

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        p = (self.root / key).resolve()
        if self.root not in p.parents:
            raise ValueError(f"key escapes the store: {key!r}")
        return p

    def put_file(self, key: str, path: Path, media_type: str) -> ObjectInfo:
        dst = self._path(key)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(dst.name + ".part")
        with open(path, "rb") as src, open(tmp, "wb") as out:
            size, digest = stream_copy(src, out)
        os.replace(tmp, dst)
        info = ObjectInfo(key=key, size=size, sha256=digest, media_type=media_type)
        meta = dst.with_name(dst.name + self.META)
        meta.write_text(json.dumps({"media_type": media_type, "sha256": digest, "size": size}))
        return info

    def get_file(self, key: str, path: Path) -> None:
        src = self._path(key)
        if not src.is_file():
            raise KeyError(key)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, path)

    def iter_bytes(self, key: str) -> Iterator[bytes]:
        src = self._path(key)
        if not src.is_file():
            raise KeyError(key)

        def gen() -> Iterator[bytes]:
            with open(src, "rb") as f:
                yield from iter(lambda: f.read(CHUNK), b"")

        return gen()

    def stat(self, key: str) -> ObjectInfo | None:
        p = self._path(key)
        meta = p.with_name(p.name + self.META)
        if not p.is_file() or not meta.is_file():
            return None
        m = json.loads(meta.read_text())
        return ObjectInfo(key=key, size=m["size"], sha256=m["sha256"], media_type=m["media_type"])

    def list(self, prefix: str) -> list[ObjectInfo]:
        base = self._path(prefix.rstrip("/")) if prefix.strip("/") else self.root
        if not base.exists():
            return []
        out = []
        for p in sorted(base.rglob("*")):
            if not p.is_file() or p.name.endswith(self.META) or p.name.endswith(".part"):
                continue
            key = p.relative_to(self.root).as_posix()
            if key.startswith(prefix):
                info = self.stat(key)
                if info is not None:
                    out.append(info)
        return out

    def modified(self, prefix: str) -> dict[str, float]:
        base = self._path(prefix.rstrip("/")) if prefix.strip("/") else self.root
        if not base.exists():
            return {}
        out = {}
        for p in base.rglob("*"):
            if p.name.endswith(self.META) or not p.is_file():
                continue  # a ".part" still being written counts: it is young by its mtime
            key = p.relative_to(self.root).as_posix()
            if key.startswith(prefix):
                try:
                    out[key] = p.stat().st_mtime
                except FileNotFoundError:  # renamed or removed meanwhile
                    pass
        return out

    def delete_prefix(self, prefix: str) -> int:
        n = len(self.list(prefix))
        base = self._path(prefix.rstrip("/"))
        if base.is_dir():
            shutil.rmtree(base)
        elif base.is_file():
            base.unlink()
            base.with_name(base.name + self.META).unlink(missing_ok=True)
        return n

    def ping(self) -> None:
        if not self.root.is_dir() or not os.access(self.root, os.W_OK):
            raise OSError(f"store directory {self.root} is not writable")

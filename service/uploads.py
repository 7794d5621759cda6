"""Streaming multipart uploads: each file part goes straight to a spool file on disk while
its SHA-256 is computed, and the size limit is enforced as the bytes arrive (413 before
the rest is read). Nothing is held in memory but the small form fields.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from python_multipart.multipart import MultipartParser, MultipartState, parse_options_header
from starlette.requests import Request

from api_schemas.errors import DoppelError, ErrorCode

MAX_FIELD_BYTES = 64 * 1024


@dataclass
class SpooledFile:
    """field: the form field; name: the client's file name (sanitised); path: spool file."""

    field: str
    name: str
    path: Path
    size: int = 0
    sha256: str = ""


@dataclass
class Upload:
    files: list[SpooledFile] = field(default_factory=list)
    fields: dict[str, str] = field(default_factory=dict)
    dir: Path | None = None
    size: int = 0

    def discard(self) -> None:
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)


def safe_name(name: str, index: int) -> str:
    base = Path(name.replace("\\", "/")).name
    base = re.sub(r"[^A-Za-z0-9._-]+", "_", base).strip("._")[:120]
    return base or f"file{index}"


async def receive(request: Request, spool_dir: Path, max_bytes: int, max_files: int) -> Upload:
    """Parse the request's multipart body into spool files and fields."""
    ctype = request.headers.get("content-type", "")
    mime, params = parse_options_header(ctype)
    if mime != b"multipart/form-data" or b"boundary" not in params:
        raise DoppelError(ErrorCode.invalid_request, "the body must be multipart/form-data",
                          'send the files as parts named "files" and the options as "options"')
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > max_bytes + 1024 * 1024:
        raise DoppelError(ErrorCode.payload_too_large,
                          f"the upload is {int(length)} bytes; the limit is {max_bytes}",
                          "upload a shorter or more compressed video")

    up = Upload(dir=spool_dir / uuid.uuid4().hex)
    up.dir.mkdir(parents=True)
    state: dict = {"headers": {}, "hname": b"", "hval": b"", "out": None, "hash": None,
                   "cur": None, "buf": bytearray()}
    error: list[DoppelError] = []

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["hname"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["hval"] += data[start:end]

    def on_header_end() -> None:
        state["headers"][state["hname"].decode("latin-1").lower()] = state["hval"]
        state["hname"], state["hval"] = b"", b""

    def on_headers_finished() -> None:
        disp, p = parse_options_header(state["headers"].get("content-disposition", b""))
        name = p.get(b"name", b"").decode("utf-8", "replace")
        filename = p.get(b"filename")
        if filename is not None:
            if len(up.files) >= max_files:
                error.append(DoppelError(ErrorCode.invalid_request,
                                         f"more than {max_files} files in one upload"))
                return
            idx = len(up.files)
            f = SpooledFile(name, safe_name(filename.decode("utf-8", "replace"), idx),
                            up.dir / f"{idx:02d}")
            up.files.append(f)
            state["cur"], state["out"], state["hash"] = f, open(f.path, "wb"), hashlib.sha256()
        else:
            state["cur"], state["buf"] = name, bytearray()

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if error:
            return
        chunk = data[start:end]
        up.size += len(chunk)
        if up.size > max_bytes:
            error.append(DoppelError(ErrorCode.payload_too_large,
                                     f"the upload exceeds the limit of {max_bytes} bytes",
                                     "upload a shorter or more compressed video"))
            return
        if state["out"] is not None:
            state["out"].write(chunk)
            state["hash"].update(chunk)
            state["cur"].size += len(chunk)
        else:
            state["buf"] += chunk
            if len(state["buf"]) > MAX_FIELD_BYTES:
                error.append(DoppelError(ErrorCode.invalid_request,
                                         f"form field {state['cur']!r} is too large"))

    def on_part_end() -> None:
        if state["out"] is not None:
            state["out"].close()
            state["cur"].sha256 = state["hash"].hexdigest()
            state["out"] = None
        elif isinstance(state["cur"], str):
            up.fields[state["cur"]] = state["buf"].decode("utf-8", "replace")
        state["headers"] = {}

    parser = MultipartParser(params[b"boundary"], {
        "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished,
        "on_part_data": on_part_data, "on_part_end": on_part_end,
    })
    try:
        async for chunk in request.stream():
            parser.write(chunk)
            if error:
                raise error[0]
        parser.finalize()
        if error:
            raise error[0]
        if parser.state != MultipartState.END:
            raise DoppelError(ErrorCode.invalid_request,
                              "the multipart body ends before its closing boundary",
                              "the upload was cut short; send it again")
    except DoppelError:
        if state["out"] is not None:
            state["out"].close()
        up.discard()
        raise
    except Exception as e:
        if state["out"] is not None:
            state["out"].close()
        up.discard()
        raise DoppelError(ErrorCode.invalid_request, f"malformed multipart body: {e}") from e
    return up

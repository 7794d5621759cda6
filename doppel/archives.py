"""Zip uploads read within limits: the one place that opens a member of an uploaded zip.

A zip's central directory declares each member's inflated size. Before a byte is
inflated, `check` refuses a zip whose declared sizes or member count pass the limits
(``Settings.zip_max_total_bytes``, ``zip_max_members``, ``zip_max_image_bytes``), and every
read is bounded by the declared size, so a member that inflates to more than it declares
is cut short and fails its CRC instead of filling memory or disk.
"""

from __future__ import annotations

import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path

from api_schemas.errors import DoppelError, ErrorCode
from doppel.settings import Settings, get_settings

CHUNK = 1024 * 1024


@dataclass(frozen=True)
class ZipLimits:
    """max_total_bytes: inflated bytes over all members; max_members: members (folders
    included); max_image_bytes: inflated bytes of one image member (read into memory)."""

    max_total_bytes: int
    max_members: int
    max_image_bytes: int

    @classmethod
    def of(cls, settings: Settings | None = None) -> ZipLimits:
        """The limits of `settings` (default: the process's settings)."""
        s = settings or get_settings()
        return cls(s.zip_max_total_bytes, s.zip_max_members, s.zip_max_image_bytes)


def _too_large(label: str, what: str) -> DoppelError:
    return DoppelError(ErrorCode.payload_too_large, f"{label} {what}",
                       "split the capture into smaller zips, or upload the videos themselves")


def check(z: zipfile.ZipFile, label: str, limits: ZipLimits | None = None) -> None:
    """Refuse (`DoppelError` payload_too_large) a zip whose member count or declared
    inflated size passes `limits`. Reads only the central directory."""
    lim = limits or ZipLimits.of()
    infos = z.infolist()
    if len(infos) > lim.max_members:
        raise _too_large(label, f"holds {len(infos)} members; the limit is {lim.max_members}")
    total = sum(i.file_size for i in infos)
    if total > lim.max_total_bytes:
        raise _too_large(label, f"inflates to {total} bytes; the limit is "
                                f"{lim.max_total_bytes}")


def open_checked(path: Path, label: str = "", limits: ZipLimits | None = None
                 ) -> zipfile.ZipFile:
    """The zip at `path`, opened and `check`-ed; `DoppelError` undecodable_media when it is
    not a readable zip. Close it (or use it as a context manager)."""
    label = label or Path(path).name
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise DoppelError(ErrorCode.undecodable_media, f"{label} is not a readable zip",
                          "the archive may be truncated; zip it again") from e
    try:
        check(z, label, limits)
    except BaseException:
        z.close()
        raise
    return z


def read_image(z: zipfile.ZipFile, name: str, label: str = "",
               limits: ZipLimits | None = None) -> bytes:
    """The bytes of image member `name`, at most ``max_image_bytes`` of them (by its
    declared size and by what is read); `DoppelError` when it is larger, empty or damaged."""
    lim = limits or ZipLimits.of()
    where = f"{label}: {name}" if label else name
    try:
        info = z.getinfo(name)
        if info.file_size > lim.max_image_bytes:
            raise _too_large(where, f"is {info.file_size} bytes inflated; the limit for a "
                                    f"frame is {lim.max_image_bytes}")
        with z.open(info) as f:
            data = f.read(lim.max_image_bytes + 1)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError) as e:
        raise DoppelError(ErrorCode.undecodable_media, f"{where} cannot be read from the zip",
                          "the archive may be damaged; zip the frames again") from e
    if len(data) > lim.max_image_bytes:
        raise _too_large(where, f"inflates past {lim.max_image_bytes} bytes")
    if not data:
        raise DoppelError(ErrorCode.empty_file, f"{where} is empty",
                          "zip the frames again; every frame must be a PNG or JPEG")
    return data


def extract(path: Path, dest: Path, label: str = "", limits: ZipLimits | None = None
            ) -> list[Path]:
    """Unpack the zip into `dest` (no path outside it; ``__MACOSX`` and folders skipped),
    streaming each member to disk within its declared size. Returns the files written."""
    label = label or Path(path).name
    dest.mkdir(parents=True, exist_ok=True)
    root = dest.resolve()
    out = []
    with open_checked(path, label, limits) as z:
        try:
            for info in z.infolist():
                if info.filename.startswith("__MACOSX") or info.is_dir():
                    continue
                target = (dest / info.filename).resolve()
                if not target.is_relative_to(root):
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with z.open(info) as src, open(target, "wb") as dst:
                    shutil.copyfileobj(src, dst, CHUNK)
                out.append(target)
        except (zipfile.BadZipFile, EOFError, NotImplementedError) as e:
            raise DoppelError(ErrorCode.undecodable_media, f"{label} is not a readable zip",
                              "the archive may be truncated; zip it again") from e
    return out

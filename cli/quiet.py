"""Keeping the `doppel` command's output to Doppel's own lines.

MediaPipe, TF Lite and absl log from C++ straight to file descriptor 2 (``W0000 ...
inference_feedback_manager.cc:114] ...``, absl's "All log messages before
absl::InitializeLog() ...", "INFO: Created TensorFlow Lite XNNPACK delegate ..."); no
environment variable of the MediaPipe wheel turns those off (``GLOG_minloglevel`` and
``TF_CPP_MIN_LOG_LEVEL`` are set too, for builds that read them). So fd 2 is replaced by a
pipe, and a thread copies what arrives to the real stderr, leaving out the lines of those
libraries. Python warnings of protobuf are filtered by the `warnings` module. At log level
``debug`` (``--verbose`` or ``DOPPEL_LOG_LEVEL=debug``) nothing is filtered.

Child processes inherit the pipe as their stderr, so what they print goes through the
same filter (and they install their own as well).
"""

from __future__ import annotations

import atexit
import os
import re
import sys
import threading
import warnings

# What third-party native code writes: glog/absl's prefix ("W0000 00:00:1797366413.518501
# 30296 file.cc:114] ..."), absl's warning before its log is initialised, TF Lite's "INFO:"
# lines, protobuf's Python warning and its source line. Such a line may follow an
# unfinished progress line on the same line of output.
NOISE = re.compile(
    rb"[IWEF]\d{4} \d\d:\d\d:\d+\.\d+\s+\d+ [^\]\s]+:\d+\]"
    rb"|WARNING: All log messages before absl::InitializeLog\(\)"
    rb"|INFO: (?:Created|Initialized) TensorFlow Lite"
    rb"|\S*google/protobuf/\S+:\d+: \w*Warning:"
    rb"|^\s*warnings\.warn\('SymbolDatabase")
# Where an unfinished line may be turning into one of those.
MAY_START = re.compile(rb"[IWEF]\d|INFO|WARN|/|^\s+w")

# Python warnings of third-party libraries that say nothing to a Doppel user.
WARNING_MESSAGES = (r"SymbolDatabase\.GetPrototype\(\) is deprecated",)

_installed = False


def clean(line: bytes) -> bytes | None:
    """One line of output (without its newline) with what MediaPipe, absl, TF Lite or
    protobuf wrote cut off: the whole line when it is theirs (None), else what came before
    theirs (an unfinished progress line), else the line as it was."""
    m = NOISE.search(line)
    if m is None:
        return line
    keep = line[: m.start()]
    return keep if keep.strip(b"\r \t") else None


def is_noise(line: bytes) -> bool:
    """Whether a line of output holds anything of MediaPipe, absl, TF Lite or protobuf."""
    return clean(line) != line


def quiet(level: str) -> None:
    """Silence third-party logs in this process (and its children) unless `level` is
    "debug". Idempotent."""
    global _installed
    if level.lower() == "debug" or _installed:
        return
    _installed = True
    os.environ.setdefault("GLOG_minloglevel", "2")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    for msg in WARNING_MESSAGES:
        warnings.filterwarnings("ignore", message=msg)
    try:
        sys.stderr.flush()
        real = os.dup(2)
        r, w = os.pipe()
        os.dup2(w, 2)
        os.close(w)
    except OSError:  # no fd 2 to speak of: nothing to filter
        return
    t = threading.Thread(target=_copy, args=(r, real), daemon=True, name="doppel-quiet")
    t.start()

    def restore() -> None:
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(real, 2)  # our end of the pipe closes: the thread sees the end
        t.join(2.0)

    atexit.register(restore)


def _copy(r: int, real: int) -> None:
    """Copy from the pipe `r` to the descriptor `real` without the noise, line by line. An
    unfinished line (the progress bar's, redrawn after a carriage return) goes out at once,
    up to where it may be turning into a noise line."""
    buf = b""
    while True:
        try:
            chunk = os.read(r, 65536)
        except OSError:
            chunk = b""
        if not chunk:
            kept = clean(buf) if buf else None
            if kept:
                _write(real, kept)
            os.close(r)
            return
        *lines, buf = (buf + chunk).split(b"\n")
        out = []
        for ln in lines:
            kept = clean(ln)
            out.append(ln + b"\n" if kept == ln else kept or b"")
        m = MAY_START.search(buf)
        cut = len(buf) if m is None else m.start()
        out.append(buf[:cut])
        buf = buf[cut:]
        data = b"".join(out)
        if data:
            _write(real, data)


def _write(fd: int, data: bytes) -> None:
    while data:
        try:
            n = os.write(fd, data)
        except OSError:
            return
        data = data[n:]

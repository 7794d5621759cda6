"""Third-party native logs are kept out of the command's stderr, the progress line is not."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.helpers.noise import third_party_lines
from tests.servers import ROOT

# A child that writes, from C level (fd 2) and from Python, what MediaPipe, absl, TF Lite and
# protobuf write, between progress lines and a line of ours.
CHILD = r"""
import os, sys, warnings
from cli.quiet import quiet
quiet(sys.argv[1])
print("\r[#####-----] 50.0%  perception", end="", file=sys.stderr, flush=True)
os.write(2, b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\n")
os.write(2, b"WARNING: All log messages before absl::InitializeLog() is called are written "
            b"to STDERR\n")
os.write(2, b"W0000 00:00:1797366334.555725   27022 inference_feedback_manager.cc:114] "
            b"Feedback manager requires a model with a single signature inference.\n")
warnings.warn("SymbolDatabase.GetPrototype() is deprecated. Please use "
              "message_factory.GetMessageClass() instead.", UserWarning)
print("\r[##########] 100.0%  perception", file=sys.stderr)
print("warning: ours", file=sys.stderr)
"""


def child(level: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", CHILD, level], cwd=ROOT, env=env,
                         capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stderr.decode()


def test_native_and_protobuf_logs_are_dropped_and_the_bar_kept():
    err = child("info")
    assert third_party_lines(err) == []
    assert err == ("\r[#####-----] 50.0%  perception\r[##########] 100.0%  perception\n"
                   "warning: ours\n")


def test_debug_lets_them_through():
    err = child("debug")
    assert len(third_party_lines(err)) >= 4

"""Checking .glb files with the Khronos glTF validator (npm `gltf-validator`, run by Node).

Install once: ``npm install --prefix tools/gltf`` (from the repository root). Then
`validate(path)` returns the validator's JSON report; ``report["issues"]["numErrors"]``,
``numWarnings``, ``numInfos`` and ``numHints`` count the findings and
``report["issues"]["messages"]`` lists them (code, message, severity 0 error .. 3 hint,
pointer).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

TOOL_DIR = Path(__file__).resolve().parents[2] / "tools" / "gltf"
SCRIPT = TOOL_DIR / "validate.mjs"


class ValidatorUnavailable(RuntimeError):
    """Node or the npm package is missing."""


def available() -> bool:
    """True when Node and the installed validator package are there."""
    return shutil.which("node") is not None and (
        TOOL_DIR / "node_modules" / "gltf-validator").is_dir()


def start(path: str | Path, max_issues: int = 100) -> subprocess.Popen:
    """Start validating one .glb / .gltf file in a Node process of its own and return it
    (`finish` reads its report), so the caller can go on working meanwhile. Raises
    `ValidatorUnavailable` when Node or the package is missing."""
    if not available():
        raise ValidatorUnavailable(
            "the glTF validator is not installed: run `npm install --prefix tools/gltf`")
    return subprocess.Popen(["node", str(SCRIPT), str(path), "--max-issues", str(max_issues)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, path: str | Path, timeout_s: float = 120.0) -> dict:
    """The report (a dict) of a validation `start` began on `path`. Raises RuntimeError
    when the validator could not produce one (unreadable file, crash, timeout)."""
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise RuntimeError(f"gltf-validator timed out on {path} after {timeout_s} s") from None
    if proc.returncode not in (0, 1) or not out.strip():
        raise RuntimeError(f"gltf-validator failed on {path} (exit {proc.returncode}): "
                           f"{err.strip()[-2000:]}")
    return json.loads(out)


def validate(path: str | Path, max_issues: int = 100, timeout_s: float = 120.0) -> dict:
    """Validate one .glb / .gltf file; returns the validator's report (a dict).

    Raises `ValidatorUnavailable` when Node or the package is missing and RuntimeError when
    the validator could not produce a report (unreadable file, crash, timeout).
    """
    return finish(start(path, max_issues), path, timeout_s)


def summary(report: dict) -> dict:
    """The counts of a report plus the codes of its errors and warnings (for metrics)."""
    issues = report.get("issues", {})
    msgs = issues.get("messages", [])
    return {
        "errors": int(issues.get("numErrors", 0)),
        "warnings": int(issues.get("numWarnings", 0)),
        "infos": int(issues.get("numInfos", 0)),
        "hints": int(issues.get("numHints", 0)),
        "codes": sorted({m["code"] for m in msgs if m.get("severity", 3) <= 1}),
    }

"""The vendored three.js: the files match the recorded sha256 list that tools/web/vendor.sh
wrote from the npm tarball, every module import the web app and the add-ons make resolves to
a vendored file, and a built wheel carries the web app."""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from service.web import STATIC, VENDOR

ROOT = Path(__file__).resolve().parents[2]
SUMS = VENDOR / "SHA256SUMS"
IMPORT = re.compile(r"""(?:^|\n)\s*(?:import|export)\s[^'";]*?from\s+['"]([^'"]+)['"]""")
IMPORT_MAP = {"three": "three/build/three.module.js", "three/addons/": "three/examples/jsm/"}


def recorded() -> dict[str, str]:
    out = {}
    for line in SUMS.read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        out[name] = digest
    return out


def test_vendored_files_match_recorded_sums():
    sums = recorded()
    on_disk = {p.relative_to(VENDOR).as_posix() for p in VENDOR.rglob("*")
               if p.is_file() and p != SUMS}
    assert on_disk == set(sums), "vendor/ and SHA256SUMS disagree; rerun tools/web/vendor.sh"
    for name, digest in sums.items():
        assert hashlib.sha256((VENDOR / name).read_bytes()).hexdigest() == digest, name


def test_vendor_script_pins_the_version_it_vendored():
    script = (ROOT / "tools/web/vendor.sh").read_text()
    version = re.search(r"^VERSION=(\S+)$", script, re.M).group(1)
    assert version == "0.187.0"
    assert re.search(r"^INTEGRITY=\"sha512-[A-Za-z0-9+/=]+\"$", script, re.M)
    listed = set(re.search(r"FILES=\(\n(.*?)\n\)", script, re.S).group(1).split())
    assert {"three/" + f for f in listed} == set(recorded())
    core = (VENDOR / "three/build/three.core.js").read_text()
    assert f"const REVISION = '{version.split('.')[1]}';" in core


def resolve(spec: str, importer: Path) -> Path:
    """Where the browser finds `spec` imported from `importer`, through the pages' import map."""
    if spec.startswith("."):
        return (importer.parent / spec).resolve()
    if spec.startswith("/static/vendor/"):
        return VENDOR / spec.removeprefix("/static/vendor/")
    if spec.startswith("/static/"):
        return STATIC / spec.removeprefix("/static/")
    for prefix, target in IMPORT_MAP.items():
        if spec == prefix or (prefix.endswith("/") and spec.startswith(prefix)):
            return VENDOR / (target + spec[len(prefix):])
    raise AssertionError(f"{importer.name} imports {spec!r}, which nothing maps")


def test_every_module_import_resolves():
    page = (STATIC / "job.html").read_text()
    for spec, target in IMPORT_MAP.items():
        assert f'"{spec}": "/static/vendor/{target}"' in page
    todo = sorted((STATIC / "js").glob("*.js"))
    seen: set[Path] = set()
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        src = mod.read_text()
        specs = IMPORT.findall(src) + re.findall(r"""import\(\s*['"]([^'"]+)['"]\s*\)""", src)
        for spec in specs:
            target = resolve(spec, mod)
            assert target.is_file(), f"{mod.name}: {spec} -> {target} is missing"
            todo.append(target)
    assert VENDOR / "three/examples/jsm/loaders/GLTFLoader.js" in seen
    assert VENDOR / "three/build/three.core.js" in seen


def test_wheel_carries_the_web_app(tmp_path):
    litter = [p for p in (ROOT / "build",) if not p.exists()]  # setuptools builds in-tree
    try:
        subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "--no-build-isolation", "-w", str(tmp_path), str(ROOT)],
                       check=True, capture_output=True, timeout=300)
    finally:
        for p in litter:
            shutil.rmtree(p, ignore_errors=True)
    wheel = next(tmp_path.glob("doppel-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("service/web/__init__.py", "service/web/static/job.html",
              "service/web/static/js/viewer.js", "service/web/static/css/app.css",
              "service/web/vendor/SHA256SUMS", "service/web/vendor/three/build/three.module.js",
              "service/web/vendor/three/examples/jsm/loaders/GLTFLoader.js"):
        assert f in names, f

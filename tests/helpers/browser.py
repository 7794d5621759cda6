"""The real headless Chromium every browser test drives (Playwright on Debian's
/usr/bin/chromium, WebGL on SwiftShader; never `playwright install`)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
# the flags of the field notes: headless, no sandbox (root in a container), SwiftShader WebGL
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic", "--enable-unsafe-swiftshader"]


@contextmanager
def chromium() -> Iterator[object]:
    """A launched Playwright `Browser`, closed on the way out; the test is skipped where
    Chromium or Playwright is missing (scripts/setup.sh installs both)."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} missing: scripts/setup.sh installs it (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()

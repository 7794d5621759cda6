"""The README documents every setting and starts with the two commands CI relies on."""

from __future__ import annotations

from doppel.settings import Settings
from tests.servers import ROOT


def test_every_setting_is_documented():
    readme = (ROOT / "README.md").read_text()
    missing = [n for n in Settings.model_fields if f"`DOPPEL_{n.upper()}`" not in readme]
    assert not missing


def test_first_lines_are_the_demo_and_test_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert lines[1:3] == ["bash scripts/demo.sh", "bash scripts/test.sh"]
    assert "bash scripts/test.sh" in (ROOT / ".ci" / "run").read_text()
    for cmd in lines[1:3]:
        assert (ROOT / cmd.split()[1]).is_file()

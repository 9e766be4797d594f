"""Names and messages from files and FMUs may hold any character (ANSI colour codes in an
FMU's log message or a scenario's file name, a NUL, undecodable bytes): the JUnit report
stays readable XML and the CI annotations carry no raw control character."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from cosim.experiment.checks import ERROR, FAIL, Case, github_annotation, visible, write_junit

REPO = Path(__file__).resolve().parents[1]
RED = "\x1b[31m"
HOSTILE = f"{RED}boom\x1b[0m \x00\x07\x7f\x9b \udcff ok\ttab"


def test_visible_escapes_control_characters():
    assert visible("plain, unicode µ ✓") == "plain, unicode µ ✓"
    assert visible(HOSTILE) == "\\x1b[31mboom\\x1b[0m \\x00\\x07\\x7f\\x9b \\udcff ok\\x09tab"
    assert visible("a\nb\tc\r", keep="\n\t") == "a\nb\tc\\x0d"


def test_junit_with_control_characters_parses(tmp_path):
    from junitparser import JUnitXml

    suite = f"{RED}scn.toml"
    cases = [
        Case(suite, f"{RED}scn.pid", "run", ERROR, f"FMU said: {HOSTILE}\nsecond line", 0.1),
        Case(suite, f"{RED}scn.pid", "crit\x01", FAIL, HOSTILE, 0.0, {"measured\x02": 1.0}),
    ]
    report = write_junit(cases, tmp_path / "r.xml")
    root = ET.parse(report).getroot()  # well-formed
    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.failures, xml.errors) == (2, 1, 1)
    [s] = list(xml)
    assert s.name == "\\x1b[31mscn.toml"
    err = next(iter(s)).result[0]
    assert (
        err.message
        == "FMU said: \\x1b[31mboom\\x1b[0m \\x00\\x07\\x7f\\x9b \\udcff ok\ttab\nsecond line"
    )
    text = report.read_text(encoding="utf-8")
    assert not any(ch in text for ch in "\x1b\x00\x01\x02\x07\x7f\x9b")
    assert root.find(".//property").get("name") == "measured\\x02"


def test_annotations_carry_no_control_character():
    note = github_annotation(Case(f"{RED}s.toml", "s.pid", "run", ERROR, HOSTILE + "\nx"))
    assert note.startswith("::error file=\\x1b[31ms.toml,title=ERROR s.pid run::")
    assert note.endswith("%0Ax")
    assert not any(ord(ch) < 0x20 or 0x7F <= ord(ch) <= 0x9F for ch in note)


def test_check_of_a_file_named_with_colour_codes_writes_readable_junit(tmp_path):
    """The reproduction: a scenario file whose name holds ANSI codes, and a bad value."""
    from junitparser import JUnitXml

    bad = tmp_path / f"{RED}bad\x1b[0m.toml"
    bad.write_text("duration = 'x'\n")
    report = tmp_path / "check.xml"
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "check", str(bad), "--junit-xml", str(report)],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, "GITHUB_ACTIONS": "true"},
    )
    assert r.returncode == 2, r.stderr
    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.errors) == (1, 1)
    assert [s.name for s in xml] == [visible(str(bad))]
    [note] = [ln for ln in r.stdout.splitlines() if ln.startswith("::error ")]
    assert "\x1b" not in note and "\\x1b[31mbad\\x1b[0m.toml" in note

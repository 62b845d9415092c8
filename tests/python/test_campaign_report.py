"""The shipped campaign/REPORT.md: it regenerates from the shipped dataset with one command,
its figures exist, and the failures it lists reproduce with the commands it prints."""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

from campaign import report
from campaign import spec as spec_mod

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"
SHIPPED = ROOT / "campaign" / "REPORT.md"


def _shipped_spec() -> pathlib.Path:
    """The spec the shipped report names in its regenerate command (the provisional
    campaign's until the default campaign's report replaces it)."""
    m = re.search(r"-m campaign report (\S+\.toml)", SHIPPED.read_text())
    assert m, "REPORT.md names no `campaign report <spec>` command"
    return ROOT / m.group(1)


SPEC = _shipped_spec()


def test_report_regenerates_from_the_shipped_dataset(tmp_path):
    spec = spec_mod.load(SPEC)
    assert spec.report == SHIPPED
    md = report.write(spec, md_path=tmp_path / "REPORT.md", figures=tmp_path / "figures")
    assert md.read_text() == SHIPPED.read_text()
    for link in re.findall(r"\]\((figures/[^)]+\.png)\)", SHIPPED.read_text()):
        assert (SHIPPED.parent / link).is_file(), link
        assert (tmp_path / link).is_file(), link


def _failures() -> list[tuple[int, str, str, str]]:
    """(N, where, what, command) of every row of the report's failure table."""
    out = []
    for line in SHIPPED.read_text().splitlines():
        m = re.match(r"\| (\d+) \| (\d+) \| (.+?) \| (.+) \| `(.+)` \|$", line)
        if m:
            out.append((int(m.group(2)), m.group(3), m.group(4), m.group(5)))
    return out


@pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")
def test_listed_failures_reproduce_with_their_commands(tmp_path):
    found = _failures()
    if not found:
        assert "## Failures\n\nNone." in SHIPPED.read_text()
        return
    # the smallest microgrid of each kind of failure
    picks = {}
    for n, where, what, cmd in sorted(found):
        picks.setdefault(what.split(" in ")[0].split(":")[0], (n, where, what, cmd))
    env = dict(os.environ, PATH=f"{DCMG.parent}{os.pathsep}{os.environ['PATH']}", PYTHONPATH=str(ROOT))
    for n, where, what, cmd in picks.values():
        cmd = cmd.replace(".venv/bin/python", sys.executable) if cmd.startswith(".venv") else cmd
        cwd = ROOT if cmd.startswith(sys.executable) else tmp_path
        r = subprocess.run(cmd, shell=True, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode != 0, (cmd, r.stderr[-2000:])
        if "campaign one" in cmd:
            first_words = what.split(":")[0].replace("\\|", "|")
            assert first_words in r.stderr, (what, r.stderr[-2000:])
        else:
            assert "does not hold" in r.stderr or "error" in r.stderr.lower(), r.stderr[-2000:]

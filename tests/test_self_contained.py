"""The repository stands alone: no absolute path and no path outside it, in any file it holds.

Anyone who clones the project elsewhere must get the same code, tests and documents. Each
finding names the file, the line and the text:

* no absolute path into a machine's own folders (a checkout, a home, ``/tmp``, ``/opt``...);
  device names (``/dev/ttyUSB0``), ``/proc`` and ``/sys`` (the kernel's interfaces) and a
  ``#!/usr/bin/env`` line are not folders of a machine but of every Linux;
* no path that climbs out of the repository (``../`` past its root, in a Markdown link or a
  string), and no document that only exists beside it (the design notes and measurement
  notes the project was started from: the project's own are under ``docs/``);
* every relative Markdown link, and every ``docs/*.md`` named anywhere, is a file of the
  repository.

Files scanned: everything git tracks, and what it would track (untracked, not ignored), but
binaries (a NUL byte: the recordings) and the lock (hashes, no paths).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()
SKIP = {"requirements-lock.txt", SELF}

# an absolute path into a machine's folders: after a quote, a space, a bracket, '=', ':' or a line start
_FOLDERS = "work|home|root|tmp|opt|mnt|srv|var|usr|etc|data|scratch"
_ABSOLUTE = re.compile(rf"(?:^|[\s\"'`(=\[:,])(/(?:{_FOLDERS})/[^\s\"'`)\]]*)")
_SHEBANG = re.compile(r"^#!/usr/bin/env ")
# documents that lived beside the repository, never in it
_OUTSIDE_DOCS = re.compile(r"\b(?:DESIGN|STYLE|ARDUCOPTER|ARDUROVER|PX4)\.md\b")
_CLIMB = re.compile(r"(?:\.\./)+(?:shared|\.library|wt)\b")
_MD_LINK = re.compile(r"\]\(([^)\s]+)\)")
_DOCS_REF = re.compile(r"(?<![\w/.-])(docs/[\w./-]+\.(?:md|json))")


def _files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.fail("tests/test_self_contained.py needs git and a checkout (git ls-files failed)")
    return sorted({f for f in out.splitlines() if f and f not in SKIP and (ROOT / f).is_file()})


def _text(rel: str) -> str | None:
    data = (ROOT / rel).read_bytes()
    if b"\0" in data[:65536]:
        return None
    return data.decode("utf-8", errors="replace")


def _findings() -> list[str]:
    found: list[str] = []
    for rel in _files():
        text = _text(rel)
        if text is None:
            continue
        here = (ROOT / rel).parent
        for n, line in enumerate(text.splitlines(), 1):
            where = f"{rel}:{n}"
            if n == 1 and _SHEBANG.match(line):
                continue
            for m in _ABSOLUTE.finditer(line):
                found.append(f"{where}: absolute path {m.group(1)!r}")
            for m in _OUTSIDE_DOCS.finditer(line):
                found.append(f"{where}: names {m.group(0)}, a document outside the repository")
            for m in _CLIMB.finditer(line):
                found.append(f"{where}: path outside the repository {m.group(0)!r}")
            if rel.endswith(".md"):
                for m in _MD_LINK.finditer(line):
                    target = m.group(1).split("#", 1)[0]
                    if not target or re.match(r"^[a-z][a-z0-9+.-]*:", target):   # anchors, URLs, mailto:
                        continue
                    path = (here / target).resolve()
                    if not path.is_relative_to(ROOT):
                        found.append(f"{where}: link {target!r} leads out of the repository")
                    elif not path.exists():
                        found.append(f"{where}: link {target!r}: no such file in the repository")
            for m in _DOCS_REF.finditer(line):
                if not (ROOT / m.group(1)).is_file():
                    found.append(f"{where}: names {m.group(1)}, which the repository does not have")
    return found


def test_no_absolute_path_and_nothing_outside_the_repository():
    found = _findings()
    assert not found, f"{len(found)} finding(s):\n" + "\n".join(found[:60])


@pytest.mark.parametrize("line,hit", [
    ('TLOG = "/' 'work/main/x.tlog"', True),
    ("see ../" "shared/ardupilot/", True),
    ("see DESIGN" ".md rule 2", True),
    ("python bench/x.py --base /" "tmp/base", True),
    ("open /dev/ttyUSB0 at 57600", False),
    ('Path("/proc/self/status")', False),
    ("docs/architecture.md rule 2", False),
])
def test_the_patterns_catch_what_they_should(line, hit):
    """The scanner's own patterns, on lines with and without a finding (so it cannot pass by matching nothing)."""
    got = bool(_ABSOLUTE.search(line) or _OUTSIDE_DOCS.search(line) or _CLIMB.search(line))
    assert got is hit

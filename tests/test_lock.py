"""tools/lock.py: the committed lock is in step with pyproject.toml, and the check catches a
stale lock, a missing pin and a missing hash, each in one line."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("lock_tool", ROOT / "tools" / "lock.py")
assert _spec is not None and _spec.loader is not None
lock = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lock)

_PYPROJECT = """\
[build-system]
requires = ["setuptools>=77"]
[project]
name = "x"
requires-python = ">=3.11"
dependencies = ["numpy>=1.26,<3", "msgspec>=0.19"]
[project.optional-dependencies]
test = ["pytest>=8"]
"""
_LOCK = """\
msgspec==0.23.0 \\
    --hash=sha256:aaaa
numpy==2.4.6 \\
    --hash=sha256:bbbb \\
    --hash=sha256:cccc
    # via x (pyproject.toml)
pytest==9.2.0 \\
    --hash=sha256:dddd
pip==26.3.1 \\
    --hash=sha256:eeee
"""


@pytest.fixture
def project(tmp_path):
    (tmp_path / "pyproject.toml").write_text(_PYPROJECT)
    (tmp_path / "requirements-build.in").write_text("# installers\npip\n")
    (tmp_path / "requirements-lock.txt").write_text(_LOCK)
    lock.stamp(tmp_path)
    return tmp_path


def test_the_committed_lock_is_in_step_with_pyproject():
    assert "in step with pyproject.toml" in lock.check(ROOT)


def test_a_stamped_lock_passes_and_records_its_inputs(project):
    first = (project / "requirements-lock.txt").read_text().splitlines()[0]
    assert first == lock.DIGEST_PREFIX + lock.digest(project)
    assert lock.check(project).startswith("requirements-lock.txt: 4 packages pinned")
    lock.stamp(project)                                               # stamping twice keeps one line
    assert (project / "requirements-lock.txt").read_text().count(lock.DIGEST_PREFIX) == 1


def test_a_changed_range_makes_the_lock_stale(project):
    py = project / "pyproject.toml"
    py.write_text(py.read_text().replace("numpy>=1.26,<3", "numpy>=2,<3"))
    with pytest.raises(lock.LockError, match=r"stale.*run `make lock`"):
        lock.check(project)


def test_comments_and_layout_of_pyproject_do_not_matter(project):
    py = project / "pyproject.toml"
    py.write_text("# a comment\n" + py.read_text().replace('dependencies = [', 'dependencies = [\n  '))
    lock.check(project)


def test_a_direct_dependency_without_a_pin_is_named(project):
    path = project / "requirements-lock.txt"
    text = path.read_text().replace("msgspec==0.23.0 \\\n    --hash=sha256:aaaa\n", "")
    path.write_text(text)
    with pytest.raises(lock.LockError, match="pins no version of msgspec"):
        lock.check(project)


def test_a_pin_without_a_hash_is_named_with_its_line(project):
    path = project / "requirements-lock.txt"
    path.write_text(path.read_text().replace("pytest==9.2.0 \\\n    --hash=sha256:dddd", "pytest==9.2.0"))
    with pytest.raises(lock.LockError, match=r"requirements-lock.txt:\d+: pytest==9.2.0 has no hash"):
        lock.check(project)


def test_diff_names_what_the_newest_versions_change(project, tmp_path):
    freeze = tmp_path / "freeze.txt"
    freeze.write_text("msgspec==0.23.0\nnumpy==2.5.0\npytest==9.2.0\nrich==14.0\n")
    out = lock.diff(project, freeze)
    assert "numpy: 2.4.6 -> 2.5.0" in out and "rich: (not in the lock) -> 14.0" in out and "msgspec" not in out


def test_the_command_line_says_one_line_and_exits_non_zero(project):
    py = project / "pyproject.toml"
    py.write_text(py.read_text().replace('"msgspec>=0.19"', '"msgspec>=0.20"'))
    tool = project / "tools"
    tool.mkdir()
    shutil.copy(ROOT / "tools" / "lock.py", tool / "lock.py")
    res = subprocess.run([sys.executable, str(tool / "lock.py"), "check"], capture_output=True, text=True)
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("error: requirements-lock.txt is stale")

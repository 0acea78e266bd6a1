"""Keep ``requirements-lock.txt`` and ``pyproject.toml`` in step (standard library only).

``make`` installs every package from the lock, pinned with hashes (pip-tools'
``pip-compile --generate-hashes``; ``pip install --require-hashes``). The lock's first line
records a digest of what it was compiled from: the project's dependency lists (runtime,
extras, build requirements, ``requires-python``) and ``requirements-build.in``. Two
subcommands:

* ``stamp``: after ``pip-compile``, write that digest line into the lock (``make lock`` runs it);
* ``check``: fail with one line when the inputs changed since the lock was compiled, or the
  lock misses a direct dependency or a hash (``make test`` and CI run it first);
* ``diff FREEZE``: what a ``pip freeze`` (``make test-latest``'s newest versions) has that
  differs from the lock.

Run from the project's root: ``python3 tools/lock.py check``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LOCK = "requirements-lock.txt"
BUILD_IN = "requirements-build.in"
DIGEST_PREFIX = "# inputs-sha256: "
_NAME = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)")
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)")


class LockError(Exception):
    """What is wrong with the lock, in one line."""


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement_lines(text: str) -> list[str]:
    return [ln.split("#", 1)[0].strip() for ln in text.splitlines() if ln.split("#", 1)[0].strip()]


def inputs(root: Path) -> dict[str, Any]:
    """What the lock is compiled from, in a canonical form (order of the lists kept)."""
    try:
        py = tomllib.loads((root / "pyproject.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise LockError(f"pyproject.toml: cannot read it: {e}") from None
    project = py.get("project", {})
    try:
        build_in = (root / BUILD_IN).read_text()
    except OSError as e:
        raise LockError(f"{BUILD_IN}: cannot read it: {e}") from None
    return {
        "requires-python": project.get("requires-python"),
        "dependencies": project.get("dependencies", []),
        "optional-dependencies": project.get("optional-dependencies", {}),
        "build-system": py.get("build-system", {}).get("requires", []),
        "build-in": _requirement_lines(build_in),
    }


def digest(root: Path) -> str:
    blob = json.dumps(inputs(root), sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()


def _direct_names(root: Path) -> set[str]:
    spec = inputs(root)
    reqs: list[str] = [*spec["dependencies"], *spec["build-in"]]
    for extra in spec["optional-dependencies"].values():
        reqs += extra
    names = set()
    for r in reqs:
        m = _NAME.match(r.strip())
        if m:
            names.add(_canon(m.group(1)))
    return names


def pins(lock_text: str) -> dict[str, str]:
    """``{canonical name: version}`` of every pinned requirement; each must carry a hash."""
    out: dict[str, str] = {}
    lines = lock_text.splitlines()
    for i, ln in enumerate(lines):
        m = _PIN.match(ln)
        if not m:
            continue
        block = [ln]
        j = i
        while block[-1].rstrip().endswith("\\") and j + 1 < len(lines):
            j += 1
            block.append(lines[j])
        if not any("--hash=sha256:" in b for b in block):
            raise LockError(f"{LOCK}:{i + 1}: {m.group(1)}=={m.group(2)} has no hash; run `make lock`")
        out[_canon(m.group(1))] = m.group(2)
    return out


def check(root: Path) -> str:
    """The one-line verdict; raises :class:`LockError` when the lock is stale or incomplete."""
    path = root / LOCK
    try:
        text = path.read_text()
    except OSError:
        raise LockError(f"{LOCK} is missing; run `make lock`") from None
    first = text.splitlines()[0] if text else ""
    if not first.startswith(DIGEST_PREFIX):
        raise LockError(f"{LOCK}:1: no '{DIGEST_PREFIX.strip()}' line; run `make lock`")
    want = digest(root)
    if first[len(DIGEST_PREFIX):].strip() != want:
        raise LockError(f"{LOCK} is stale: pyproject.toml's dependencies or {BUILD_IN} changed since it was "
                        f"compiled; run `make lock`")
    pinned = pins(text)
    missing = sorted(_direct_names(root) - set(pinned))
    if missing:
        raise LockError(f"{LOCK} pins no version of {', '.join(missing)}; run `make lock`")
    return f"{LOCK}: {len(pinned)} packages pinned with hashes, in step with pyproject.toml"


def stamp(root: Path) -> str:
    path = root / LOCK
    try:
        lines = path.read_text().splitlines()
    except OSError:
        raise LockError(f"{LOCK} is missing; run pip-compile first (`make lock`)") from None
    lines = [ln for ln in lines if not ln.startswith(DIGEST_PREFIX)]
    path.write_text("\n".join([DIGEST_PREFIX + digest(root), *lines]) + "\n")
    return check(root)


def diff(root: Path, freeze: Path) -> str:
    """One line per package whose version in ``freeze`` (``pip freeze``) differs from the lock."""
    try:
        text = freeze.read_text()
    except OSError as e:
        raise LockError(f"{freeze}: cannot read it: {e}") from None
    locked = pins((root / LOCK).read_text())
    fresh = {_canon(m.group(1)): m.group(2) for ln in text.splitlines() if (m := _PIN.match(ln))}
    rows = [f"  {n}: {locked.get(n, '(not in the lock)')} -> {v}" for n, v in sorted(fresh.items())
            if locked.get(n) != v]
    rows += [f"  {n}: {v} -> (not installed)" for n, v in sorted(locked.items()) if n not in fresh
             and n not in {"pip", "setuptools", "wheel"}]
    return "\n".join(rows) if rows else "  none: the newest allowed versions are the locked ones"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tools/lock.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("command", choices=("check", "stamp", "diff"),
                    help="check the lock, stamp it after pip-compile, or diff a pip freeze against it")
    ap.add_argument("freeze", nargs="?", type=Path, help="diff only: a `pip freeze` output file")
    ap.add_argument("--root", type=Path, default=ROOT, help="the project's root (default: this checkout)")
    args = ap.parse_args(argv)
    if args.command == "diff" and args.freeze is None:
        ap.error("diff needs the pip freeze file")
    try:
        if args.command == "diff":
            print(diff(args.root, args.freeze))
        else:
            print((check if args.command == "check" else stamp)(args.root))
    except LockError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m protocol.scenario``: validate scenario files; print their JSON Schema or field reference.

    python -m protocol.scenario deploy/scenarios/paper.toml    # one line: ok, or what is wrong (exit 2)
    python -m protocol.scenario --schema > scenario.schema.json  # JSON Schema (draft 2020-12) for editors
    python -m protocol.scenario --doc                          # one line per key: type, default, range, meaning

Everything printed is derived from the field declarations in :mod:`protocol.scenario`.
"""

from __future__ import annotations

import argparse
import json

from protocol.cli import run_main
from protocol.scenario import json_schema, load, reference


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m protocol.scenario", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="*", metavar="FILE", help="scenario files to validate (one line each)")
    p.add_argument("--schema", action="store_true", help="print the JSON Schema (draft 2020-12) of scenario files")
    p.add_argument("--doc", action="store_true", help="print one line per key: type, default, range, meaning")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not (args.files or args.schema or args.doc):
        p.error("give FILE(s), --schema or --doc")
    if args.schema:
        print(json.dumps(json_schema(), indent=2))
    if args.doc:
        print("\n".join(reference()))
    for f in args.files:
        sc = load(f)
        print(f"{f}: ok ({sc.name}: UGVs {len(sc.ugvs)}, UAVs {len(sc.uavs)}, targets {sc.targets.count})")
    return 0


if __name__ == "__main__":
    run_main(main)

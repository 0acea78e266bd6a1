"""The message path, old codec against new, in one run: decode + validate per message.

    .venv/bin/python bench/bench_messages.py [--baseline f0d9d74] [--rounds 5] [--write bench/results/messages.md]

The message mix is a paper game's: ``paper.toml``, seed 1, played in process with the
current tree, every payload any node published (``MemoryHub.log``); ``--mix FILE`` reads
one saved by ``--save-mix FILE`` instead. The old codec is ``protocol/messages.py`` of
``--baseline`` (a git revision), taken with ``git show`` into a temporary module: it is
not a second copy in the package. Both codecs read the same bytes (the wire is the same).

Per round and per codec (alternating, old first, so a machine that slows down moves both),
every payload of the mix is decoded ``--inner`` times; a payload's figure is the mean of
those, the round's figure the median over the mix (and the mean, and per type). Figures
are medians over rounds. Also: ``encode`` per message the same way; the decode time summed
over the game's payloads as a share of the game's CPU time (``time.process_time`` of
``play_in_process``, current tree: an in-process game decodes each payload once, whatever
the number of subscribers); and the lines of ``protocol/`` at the baseline and now.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgpack  # noqa: E402

from protocol import messages as new  # noqa: E402


def old_codec(rev: str, tmp: Path) -> ModuleType:
    """``protocol/messages.py`` at ``rev``, imported as a module of its own."""
    src = subprocess.run(["git", "show", f"{rev}:protocol/messages.py"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    path = tmp / f"messages_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod  # dataclasses look the module up while building the classes
    spec.loader.exec_module(mod)
    return mod


def play_mix(scenario: str, seed: int) -> tuple[list[bytes], float]:
    """Every payload of one in-process game, and the game's CPU seconds."""
    from protocol import scenario as scen  # noqa: PLC0415 - only when a game is played
    from protocol.bus import MemoryHub  # noqa: PLC0415
    from sim.game import play_in_process  # noqa: PLC0415

    hub = MemoryHub()
    hub.log = []
    c0 = time.process_time()
    play_in_process(scen.load(ROOT / scenario), seed, hub=hub)
    return [p for _, p in hub.log], time.process_time() - c0


def per_payload(fn: Callable[[Any], Any], items: list[Any], inner: int) -> list[float]:
    """Seconds per call of ``fn`` on each item (the mean of ``inner`` calls)."""
    out = []
    clock = time.perf_counter
    for x in items:
        t0 = clock()
        for _ in range(inner):
            fn(x)
        out.append((clock() - t0) / inner)
    return out


def lines_of(rev: str | None) -> int:
    """Lines of the Python files of ``protocol/`` at ``rev`` (None: the working tree)."""
    if rev is None:
        return sum(len(p.read_text().splitlines()) for p in (ROOT / "protocol").rglob("*.py"))
    names = subprocess.run(["git", "ls-tree", "-r", "--name-only", rev, "protocol/"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.split()
    return sum(len(subprocess.run(["git", "show", f"{rev}:{n}"], cwd=ROOT, check=True, capture_output=True,
                                  text=True).stdout.splitlines()) for n in names if n.endswith(".py"))


def machine() -> str:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return f"nproc = {os.cpu_count()}, {model}, Python {platform.python_version()}, load average {load}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default="f0d9d74", help="git revision of the old codec")
    ap.add_argument("--scenario", default="deploy/scenarios/paper.toml")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--mix", type=Path, help="a mix saved by --save-mix (else a game is played)")
    ap.add_argument("--save-mix", type=Path)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--inner", type=int, default=20)
    ap.add_argument("--write", type=Path, help="write the figures as markdown here")
    args = ap.parse_args()

    load_before = machine()
    game_cpu = None
    if args.mix is not None:
        saved = msgpack.unpackb(args.mix.read_bytes(), raw=False)  # payloads, or [key, payload] pairs
        payloads = [bytes(p[1] if isinstance(p, list) else p) for p in saved]
    else:
        payloads, game_cpu = play_mix(args.scenario, args.seed)
    if args.save_mix is not None:
        args.save_mix.write_bytes(msgpack.packb(payloads, use_bin_type=True))
    types = [type(new.decode(p).msg).__name__ for p in payloads]

    with tempfile.TemporaryDirectory() as tmp:
        old = old_codec(args.baseline, Path(tmp))
        envs = {"old": [old.decode(p) for p in payloads], "new": [new.decode(p) for p in payloads]}
        assert all(new.to_dict(b.msg) == old.to_dict(a.msg) and (a.src, a.seq) == (b.src, b.seq)
                   for a, b in zip(envs["old"], envs["new"], strict=True)), "the codecs disagree on the mix"
        codecs = {"old": old, "new": new}
        dec: dict[str, list[list[float]]] = defaultdict(list)
        enc: dict[str, list[list[float]]] = defaultdict(list)
        for _ in range(args.rounds):
            for name, mod in codecs.items():
                dec[name].append(per_payload(mod.decode, payloads, args.inner))
                enc[name].append(per_payload(lambda e, mod=mod: mod.encode(e.msg, e.src, e.seq), envs[name],
                                             args.inner))

    def fig(rounds: list[list[float]], pick: Callable[[list[float]], float]) -> float:
        return statistics.median(pick(r) for r in rounds) * 1e6

    by_type: dict[str, list[int]] = defaultdict(list)
    for j, t in enumerate(types):
        by_type[t].append(j)
    rows = [("decode + validate, median over the mix", fig(dec["old"], statistics.median),
             fig(dec["new"], statistics.median)),
            ("decode + validate, mean over the mix", fig(dec["old"], statistics.fmean),
             fig(dec["new"], statistics.fmean)),
            ("encode, median over the mix", fig(enc["old"], statistics.median), fig(enc["new"], statistics.median))]
    for t in sorted(by_type, key=lambda t: -len(by_type[t])):
        idx = by_type[t]
        rows.append((f"decode {t} ({len(idx)} of the mix)",
                     *(fig(dec[n], lambda r, idx=idx: statistics.median(r[i] for i in idx)) for n in ("old", "new"))))
    total = {n: statistics.median(sum(r) for r in dec[n]) for n in ("old", "new")}
    loc = {"old": lines_of(args.baseline), "new": lines_of(None)}
    loc_msg = {"old": len(subprocess.run(["git", "show", f"{args.baseline}:protocol/messages.py"], cwd=ROOT,
                                         check=True, capture_output=True, text=True).stdout.splitlines()),
               "new": len((ROOT / "protocol" / "messages.py").read_text().splitlines())}

    cmd = " ".join([".venv/bin/python", "bench/bench_messages.py", *sys.argv[1:]])
    out = [f"- command: `{cmd}`",
           f"- machine at the start: {load_before}",
           f"- machine at the end: {machine()}",
           f"- mix: {len(payloads)} payloads of {'a saved mix' if args.mix else f'{args.scenario}, seed {args.seed}'}"
           f"; old codec: `protocol/messages.py` of {args.baseline}; {args.rounds} rounds x {args.inner} calls per "
           "payload, alternating; medians of rounds",
           "",
           "| figure (us per message) | old (dataclasses + hand checks) | new (msgspec) | old / new |",
           "|---|---|---|---|"]
    out += [f"| {name} | {a:.2f} | {b:.2f} | {a / b:.1f}x |" for name, a, b in rows]
    out += ["",
            f"Decoding every payload of the game once: {total['old'] * 1e3:.1f} ms old, "
            f"{total['new'] * 1e3:.1f} ms new."]
    if game_cpu is not None:
        rest = game_cpu - total["new"]
        out.append(f"The game took {game_cpu:.1f} CPU s in process (current tree): decoding is "
                   f"{100 * total['new'] / game_cpu:.2f}% of it now; with the old codec it would be "
                   f"{100 * total['old'] / (rest + total['old']):.2f}% (the same game, its decoding swapped).")
    out += ["",
            f"Lines of `protocol/**/*.py`: {loc['old']} at {args.baseline}, {loc['new']} now; "
            f"`protocol/messages.py`: {loc_msg['old']} -> {loc_msg['new']}."]
    text = "\n".join(out) + "\n"
    print(text)
    if args.write is not None:
        args.write.write_text(f"# The message path: dataclass codec vs msgspec\n\n{text}")


if __name__ == "__main__":
    main()

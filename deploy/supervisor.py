"""The launcher's supervisor: restart crashed children with backoff (like ROS 2 launch ``respawn``).

A child that exits non-zero or is killed by a signal while the game runs is restarted after a
backoff delay: ``backoff_initial_s`` (default 0.2 s) doubling at each consecutive crash up to
``backoff_max_s`` (default 5 s); the delay starts over once the child has stayed up
``stable_s``. At most ``max_restarts`` restarts in any ``window_s`` (default 5 in 60 s): one
more crash and the child is *lost for good*, and the launcher stops the game. A child that
exits 0 has finished (game over) and is not restarted. Children started with
``respawn=False`` (sim, the simulated autopilots: a vehicle does not reboot mid-flight) are
watched but never restarted: their crash ends the game.

Every crash and restart is printed with the child's name and exit status or signal, and
counted; :meth:`Supervisor.report` is the ``supervisor`` section of ``metrics.json``
(``run.supervisor``) and :func:`summary_line` its line in the launcher's summary.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.errors import MttError

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec (Linux)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass(frozen=True)
class RestartPolicy:
    """How crashed children are restarted (``deploy.launch --restart-*`` flags)."""

    enabled: bool = True
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 5.0
    max_restarts: int = 5
    window_s: float = 60.0
    stable_s: float = 10.0

    def __post_init__(self) -> None:
        if not (0 <= self.backoff_initial_s <= self.backoff_max_s):
            raise PolicyError("backoff", f"expected 0 <= initial ({self.backoff_initial_s}) <= max "
                                         f"({self.backoff_max_s})")
        if self.max_restarts < 0 or self.window_s <= 0:
            raise PolicyError("budget", f"expected max_restarts >= 0 ({self.max_restarts}) and window_s > 0 "
                                        f"({self.window_s})")

    def delay_s(self, consecutive: int) -> float:
        """Backoff before restart number ``consecutive`` (1-based) of a crash streak."""
        return float(min(self.backoff_max_s, self.backoff_initial_s * 2.0 ** max(consecutive - 1, 0)))


class PolicyError(MttError):
    """A restart policy that cannot work."""

    def __init__(self, what: str, why: str) -> None:
        super().__init__(f"restart policy: {what}: {why}")
        self.what = what
        self.why = why


def describe_exit(returncode: int) -> str:
    """``-9`` -> ``killed by SIGKILL``; ``1`` -> ``exit status 1``."""
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit status {returncode}"


@dataclass
class Child:
    name: str
    argv: list[str]
    respawn: bool
    proc: subprocess.Popen[bytes]
    started: float
    crashes: int = 0
    restarts: int = 0
    streak: int = 0
    restart_times: deque[float] = field(default_factory=deque)
    latencies_s: list[float] = field(default_factory=list)   # crash noticed -> running again
    exits: list[str] = field(default_factory=list)
    due: float | None = None      # restart scheduled at this monotonic time
    crashed_at: float = 0.0
    lost: str | None = None       # why it is lost for good


class Supervisor:
    """The launcher's children: own process groups, restarted on crash, stopped together."""

    def __init__(self, log_dir: Path, policy: RestartPolicy | None = None, out: Any = None,
                 append: bool = False) -> None:
        self.append = append  # logs of a resumed game go on after the first life's
        self.children: dict[str, Child] = {}
        self.log_dir = log_dir
        self.policy = policy or RestartPolicy()
        self.out = out or sys.stdout
        self.active = True    # restarts only while the game runs
        log_dir.mkdir(parents=True, exist_ok=True)

    @property
    def procs(self) -> list[tuple[str, subprocess.Popen[bytes]]]:
        return [(c.name, c.proc) for c in self.children.values()]

    def _spawn(self, name: str, argv: list[str], append: bool) -> subprocess.Popen[bytes]:
        logf = open(self.log_dir / f"{name.replace('/', '-')}.log", "ab" if append else "wb")
        if append:
            logf.write(f"\n---- launch: restarted {name} ----\n".encode())
            logf.flush()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            return subprocess.Popen([sys.executable, *argv], stdout=logf, stderr=subprocess.STDOUT, env=env,
                                    preexec_fn=_die_with_parent, start_new_session=True)
        finally:
            logf.close()

    def start(self, name: str, argv: list[str], respawn: bool = True) -> subprocess.Popen[bytes]:
        p = self._spawn(name, argv, append=self.append)
        self.children[name] = Child(name, list(argv), respawn, p, time.monotonic())
        return p

    def _say(self, line: str) -> None:
        print(f"launch: {line}", file=self.out, flush=True)

    def poll(self) -> Child | None:
        """Notice exits, schedule and run restarts; returns a child lost for good (else None)."""
        now = time.monotonic()
        pol = self.policy
        for c in self.children.values():
            if c.lost is not None:
                continue
            if c.due is not None:
                if now >= c.due and self.active:
                    c.proc = self._spawn(c.name, c.argv, append=True)
                    c.started = now
                    c.due = None
                    c.restarts += 1
                    c.restart_times.append(now)
                    c.latencies_s.append(now - c.crashed_at)
                    self._say(f"{c.name} restarted (restart {c.restarts}, pid {c.proc.pid}, "
                              f"{now - c.crashed_at:.2f} s after the crash)")
                continue
            rc = c.proc.poll()
            if rc is None or rc == 0 or not self.active:
                if rc is None and now - c.started >= pol.stable_s:
                    c.streak = 0
                continue
            c.crashes += 1
            c.crashed_at = now
            how = describe_exit(rc)
            c.exits.append(how)
            if not c.respawn or not pol.enabled:
                c.lost = f"{how}; {'restarts are off (--no-restart)' if c.respawn else 'not restartable'}"
                self._say(f"{c.name} crashed ({how}); not restarted")
                return c
            while c.restart_times and now - c.restart_times[0] > pol.window_s:
                c.restart_times.popleft()
            if len(c.restart_times) >= pol.max_restarts:
                c.lost = (f"{how}; {len(c.restart_times)} restarts within {pol.window_s:g} s already "
                          f"(--max-restarts {pol.max_restarts} per --restart-window {pol.window_s:g})")
                self._say(f"{c.name} crashed ({how}); restart budget exhausted")
                return c
            c.streak += 1
            delay = pol.delay_s(c.streak)
            c.due = now + delay
            self._say(f"{c.name} crashed ({how}); restarting in {delay:.2f} s (crash {c.crashes})")
        return None

    def report(self) -> dict[str, Any]:
        """The ``supervisor`` section of metrics.json."""
        nodes = {}
        for c in self.children.values():
            if c.crashes or c.restarts:
                nodes[c.name] = {"crashes": c.crashes, "restarts": c.restarts, "exits": list(c.exits),
                                 "restart_latency_s": [round(x, 3) for x in c.latencies_s],
                                 **({"lost": c.lost} if c.lost else {})}
        pol = self.policy
        return {"crashes": sum(c.crashes for c in self.children.values()),
                "restarts": sum(c.restarts for c in self.children.values()),
                "nodes": nodes,
                "policy": {"enabled": pol.enabled, "backoff_initial_s": pol.backoff_initial_s,
                           "backoff_max_s": pol.backoff_max_s, "max_restarts": pol.max_restarts,
                           "window_s": pol.window_s}}

    def stop(self, grace_s: float = 5.0, last: tuple[str, ...] = ()) -> None:
        """SIGTERM every child, then SIGKILL what is left after ``grace_s``; the ``last`` ones after the rest."""
        self.active = False
        for c in self.children.values():
            c.due = None
        first = [c for c in self.children.values() if c.name not in last]
        self._stop(first, grace_s)
        self._stop([c for c in self.children.values() if c.name in last], grace_s)

    @staticmethod
    def _stop(children: list[Child], grace_s: float) -> None:
        for c in children:
            if c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for c in children:
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                c.proc.wait()


def summary_line(report: dict[str, Any]) -> str:
    """One line for the launcher's summary."""
    if not report.get("crashes"):
        return "  supervisor: no crash"
    per = ", ".join(f"{n} {d['crashes']}" for n, d in sorted(report["nodes"].items()))
    lat = sorted(x for d in report["nodes"].values() for x in d["restart_latency_s"])
    tail = f"; restart delay median {lat[len(lat) // 2]:.2f} s, max {lat[-1]:.2f} s" if lat else ""
    return f"  supervisor: {report['crashes']} crashes ({per}), {report['restarts']} restarts{tail}"

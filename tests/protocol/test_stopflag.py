"""protocol.cli.StopFlag: the shells' SIGINT/SIGTERM flag must stop a process whatever the signals' timing.

A sensor process was once found alive after its game, deadlocked inside its own SIGTERM
handler: the handler called ``threading.Event.set``, and a second SIGTERM arrived while the
first handler held the Event's lock. The flag's handler now only assigns a bool.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from protocol.cli import StopFlag

ROOT = Path(__file__).resolve().parents[2]

CHILD = """
import time
from protocol.cli import StopFlag
stop = StopFlag().install(on_signal=lambda: None)
print("ready", flush=True)
while not stop.wait(0.001):
    pass
t_end = time.monotonic() + 1.0
while time.monotonic() < t_end:   # shutting down while more signals keep coming
    pass
print("stopped", flush=True)
"""


def test_a_storm_of_sigterms_stops_the_process_cleanly() -> None:
    """A second signal inside the first handler: with an Event, the handlers nested until the
    process deadlocked on the Event's lock or died of RecursionError (both seen)."""
    for _ in range(3):
        p = subprocess.Popen([sys.executable, "-c", CHILD], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.7 and p.poll() is None:   # within the 1 s the child keeps running
            try:
                os.kill(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                break
        try:
            out, err = p.communicate(timeout=10)
        finally:
            p.kill()
        assert p.returncode == 0 and "stopped" in out, err[-2000:]


def test_set_wait_and_the_handler() -> None:
    f = StopFlag()
    t0 = time.monotonic()
    assert f.wait(0.05) is False and time.monotonic() - t0 >= 0.05
    f.set()
    assert f.is_set() and f.wait(10.0) is True

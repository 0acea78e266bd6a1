"""deploy.credentials: the files it writes, and a router built from them over real zenoh sessions.

The router is the generated config (usrpwd + ACL); every client is a real session with one
generated identity. What the game needs passes; what a role has no right to is refused
by the router, or dropped and counted by the receiver's source check.
"""

from __future__ import annotations

import socket
import stat
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from deploy.credentials import RouterSpec, anchored_paths, generate
from deploy.launch import _parser, _security
from protocol import keys
from protocol.bus import ZenohBus, ZenohOptions, open_router
from protocol.cli import UsageError
from protocol.identity import CredentialsError, find, load, with_identity
from protocol.messages import Assignment, Cmd, Detection, Tick, Tracks, Truth, encode

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"  # sensors 0, 1 (UGVs) and 2 (UAV)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _until(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("creds")
    generate(str(SMALL), out, game="sec")
    return out


def test_every_process_gets_an_identity_and_a_certificate(creds: Path) -> None:
    # a bridge identity for every sensor: UGVs may drive through ArduRover (deploy.launch --ugv-link mavlink)
    names = {"sim", "fusion", "viz", "sensor-0", "sensor-1", "sensor-2", "bridge-0", "bridge-1", "bridge-2", "router"}
    assert {p.name for p in creds.iterdir() if p.is_dir()} == names
    ca = x509.load_pem_x509_certificate((creds / "ca.pem").read_bytes())
    passwords = set()
    for n in names:
        d = creds / n
        assert stat.S_IMODE(d.stat().st_mode) == 0o700
        assert stat.S_IMODE((d / "key.pem").stat().st_mode) == 0o600
        assert stat.S_IMODE((d / "identity.toml").stat().st_mode) == 0o600
        doc = tomllib.loads((d / "identity.toml").read_text())
        assert doc["name"] == doc["user"] == n and doc["game"] == "sec"
        passwords.add(doc["password"])
        cert = x509.load_pem_x509_certificate((d / "cert.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == n
        cert.verify_directly_issued_by(ca)  # raises if not signed by this set's CA
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert (ExtendedKeyUsageOID.SERVER_AUTH in eku) == (n == "router")  # a process cannot pose as a router
    assert len(passwords) == len(names)
    users = (creds / "router" / "users.txt").read_text().split()
    assert sorted(u.split(":")[0] for u in users) == sorted(names)
    assert "ca-key" not in " ".join(p.name for p in creds.rglob("*"))  # the CA's key is not kept
    readme = (creds / "README.txt").read_text()
    assert "sensor-1  (process sensor/1)" in readme and "mtt/sec/sensor/1/detection" in readme
    zenoh.Config.from_file(str(creds / "router" / "router.json5"))  # a config zenoh loads


def test_a_new_set_replaces_the_old(tmp_path: Path) -> None:
    generate(str(SMALL), tmp_path, game="g1")
    (tmp_path / "sensor-9").mkdir()  # not ours: kept
    first = (tmp_path / "ca.pem").read_bytes()
    generate(str(SMALL), tmp_path, game="g1", routers=(RouterSpec("hostA", ("10.1.0.1",)),))
    assert (tmp_path / "ca.pem").read_bytes() != first
    assert not (tmp_path / "router").exists() and (tmp_path / "hostA" / "router.json5").is_file()
    assert (tmp_path / "sensor-9").is_dir()
    assert "tls/10.1.0.1:7448" in (tmp_path / "hostA" / "router.json5").read_text()


def test_identity_lookup_order(creds: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    monkeypatch.delenv("MTT_CREDENTIALS", raising=False)
    assert find(None, "sec") is None  # no default folder: no identity
    (tmp_path / "cfg" / "mtt" / "sec").mkdir(parents=True)
    src = find(None, "sec")
    assert src is not None and not src.explicit
    monkeypatch.setenv("MTT_CREDENTIALS", str(creds))
    src = find(None, "sec")
    assert src is not None and src.explicit and src.folder == creds
    assert find(str(tmp_path), "sec") is not None and find(str(creds), "sec", insecure=True) is None
    assert load(creds, "sensor-1").user == "sensor-1"
    assert load(creds / "sensor-1", "sensor-1").certificate == (creds / "sensor-1" / "cert.pem").resolve()
    with pytest.raises(CredentialsError, match="identity of 'sensor-1', not of 'sensor-0'"):
        load(creds / "sensor-1", "sensor-0")
    with pytest.raises(CredentialsError, match="no identity for 'sensor-7'"):
        load(creds, "sensor-7")
    opts = with_identity(ZenohOptions(credentials=str(creds), credentials_explicit=True, cfg=(("a", "1"),)), "sensor/1")
    assert ("transport/auth/usrpwd/user", '"sensor-1"') in opts.cfg and opts.cfg[-1] == ("a", "1")


def test_cli_help_and_bad_input(tmp_path: Path) -> None:
    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "deploy.credentials", *argv], cwd=ROOT, capture_output=True,
                              text=True, timeout=60)

    r = run("--help")
    assert r.returncode == 0 and "--out" in r.stdout
    for argv, what in ((["nope.toml", "--out", str(tmp_path)], "nope.toml"),
                       ([str(SMALL), "--out", str(tmp_path), "--router", "sensor-1"], "--router"),
                       ([str(SMALL), "--out", str(tmp_path), "--game", "a b"], "--game")):
        r = run(*argv)
        assert r.returncode == 2 and what in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run(str(SMALL), "--out", str(tmp_path / "c"), "-q")
    assert r.returncode == 0 and (tmp_path / "c" / "sensor-0" / "identity.toml").is_file()


# --------------------------------------------------------------------------- real sessions
class Game:
    """A router from the generated config and one bus per identity, on a free loopback port."""

    def __init__(self, creds: Path) -> None:
        self.creds = creds
        self.ep = f"tcp/127.0.0.1:{_port()}"
        cfg_file = str(creds / "router" / "router.json5")
        self.router = open_router(listen=(self.ep,), config_file=cfg_file, cfg=anchored_paths(cfg_file))
        self.buses: list[ZenohBus] = []

    def bus(self, process: str) -> ZenohBus:
        b = ZenohBus("sec", process, ZenohOptions(connect=(self.ep,), credentials=str(self.creds),
                                                  credentials_explicit=True))
        self.buses.append(b)
        return b

    def raw(self, user: str | None = None, password: str | None = None) -> Any:
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", f'["{self.ep}"]')
        c.insert_json5("scouting/multicast/enabled", "false")
        if user is not None:
            c.insert_json5("transport/auth/usrpwd/user", f'"{user}"')
            c.insert_json5("transport/auth/usrpwd/password", f'"{password}"')
        return zenoh.open(c)

    def close(self) -> None:
        for b in self.buses:
            b.close()
        self.router.close()


@pytest.fixture
def game(creds: Path) -> Iterator[Game]:
    g = Game(creds)
    yield g
    g.close()


def test_sessions_without_the_right_credentials_are_refused(game: Game, creds: Path) -> None:
    good = tomllib.loads((creds / "sensor-1" / "identity.toml").read_text())["password"]
    for user, pw in ((None, None), ("sensor-1", "wrong"), ("mallory", good)):
        with pytest.raises(zenoh.ZError):
            game.raw(user, pw)
    game.raw("sensor-1", good).close()
    with pytest.raises(ConnectionError, match="without credentials"):
        ZenohBus("sec", "sensor/1", ZenohOptions(connect=(game.ep,)))


def test_the_game_passes_and_nothing_else(game: Game) -> None:
    sim, fusion, s0, s1 = game.bus("sim"), game.bus("fusion"), game.bus("sensor/0"), game.bus("sensor/1")
    at_sim: list[tuple[str, Any]] = []
    at_s0: list[tuple[str, Any]] = []
    at_s1: list[tuple[str, Any]] = []
    alive: list[tuple[str, str, bool]] = []
    sim.subscribe("**", lambda k, e: at_sim.append((k, e.msg)))
    for expr in ("clock", "sensor/0/assignment", "sensor/*/pose", "fusion/tracks"):
        s0.subscribe(expr, lambda k, e: at_s0.append((k, e.msg)))
    for expr in ("sensor/1/assignment", "fusion/tracks", "sensor/1/cmd"):
        s1.subscribe(expr, lambda k, e: at_s1.append((k, e.msg)))
    truth = []
    s0.session.declare_subscriber("mtt/sec/world/truth", lambda s: truth.append(s))   # no right to it
    s0.session.declare_subscriber("mtt/sec/**", lambda s: truth.append(s) if "truth" in str(s.key_expr) else None)
    sim.watch_alive(lambda r, i, up: alive.append((r, i, up)))
    sim.serve(keys.SCENARIO, lambda: b"the scenario")
    s0.declare_alive("sensor", 0)
    s0.declare_alive("fusion", 0)  # not its token
    time.sleep(0.5)
    # what the game does
    assert s0.query(keys.SCENARIO, 2.0) == b"the scenario"
    sim.publish("clock", Tick(seq=1, t_s=0.5, dt_s=0.5))
    s0.publish("sensor/0/cmd", Cmd(0, 0.5, 1.0, 0.0))
    fusion.publish("sensor/0/assignment", Assignment(0, 0.5, "detect", -1, 0.0, 0.0))
    # what sensor 0 may not do: the router refuses it
    s0.publish("sensor/1/cmd", Cmd(1, 0.5, 9.0, 0.0))
    s0.publish("sensor/1/assignment", Assignment(1, 0.5, "detect", -1, 0.0, 0.0))
    s0.publish("fusion/tracks", Tracks(t_s=0.5, tracks=()))
    s0.publish("sensor/1/detection", Detection(1, 0.5, 1, 0.0, 0.0, 10.0, 1.0, ()))
    sim.publish("world/truth", Truth(t_s=0.5, targets=(), sensors=()))
    assert _until(lambda: len(at_s0) >= 2 and any(k == "sensor/0/cmd" for k, _ in at_sim))
    time.sleep(0.5)
    assert sorted(k for k, _ in at_s0) == ["clock", "sensor/0/assignment"]
    assert at_s1 == []
    assert sorted({k for k, _ in at_sim}) == ["clock", "sensor/0/assignment", "sensor/0/cmd", "world/truth"]
    assert truth == []
    assert ("sensor", "0", True) in alive and ("fusion", "0", True) not in alive
    # a message sensor 0 may send, that says it is someone else's: dropped and counted by the receiver
    s0.put_bytes("sensor/0/cmd", encode(Cmd(0, 1.0, 1.0, 0.0), "sensor/1", 99))   # envelope lies
    s0.put_bytes("sensor/0/cmd", encode(Cmd(1, 1.0, 1.0, 0.0), "sensor/0", 100))  # body lies
    assert _until(lambda: sim.stats.mismatched["sensor/0/cmd"] == 2)
    assert [m for k, m in at_sim if k == "sensor/0/cmd"] == [Cmd(0, 0.5, 1.0, 0.0)]


def test_launch_security_choices(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def ns(*extra: str) -> Any:
        return _parser().parse_args([str(SMALL), *extra])

    assert _security(ns("--insecure"), tmp_path) == (None, None)
    assert "WARNING: --insecure: no authentication and no access control" in capsys.readouterr().err
    folder, router_cfg = _security(ns("--game", "g2"), tmp_path)  # the default: a new set for the run
    assert folder == tmp_path / "credentials" and router_cfg == str(folder / "router" / "router.json5")
    assert "mtt/g2/sensor/1/detection" in Path(router_cfg).read_text()
    assert _security(ns("--credentials", str(folder)), tmp_path / "other") == (folder, router_cfg)
    for extra, what in ((["--insecure", "--credentials", str(folder)], "choose one"),
                        (["--no-router"], "--credentials DIR"),
                        (["--credentials", str(tmp_path / "nothing")], "no router/router.json5")):
        with pytest.raises(UsageError, match=what):
            _security(ns(*extra), tmp_path)

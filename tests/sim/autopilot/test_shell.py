"""The shell (python -m sim.autopilot): bad input in one line, pymavlink and MAVSDK clients."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from protocol.frames import GeoFrame  # noqa: E402

from .helpers import PAPER, ROOT  # noqa: E402


# --------------------------------------------------------------------------- the shell
def _run_cli(*argv: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim.autopilot", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("argv, needle", [
    (["--id", "0", "--signing-key", "/nonexistent/key"], "no such file"),
    (["--id", "0", "--listen", "tcp:127.0.0.1:99999"], "--listen"),
    (["--id", "0", "--scenario", str(PAPER)], "is a UGV"),
    (["--id", "-3"], "--id"),
    (["--id", "0", "--speedup", "0"], "--speedup"),
    (["--id", "0", "--param", "NOPE=1"], "unknown parameter"),
])
def test_cli_bad_input_is_one_line(argv, needle) -> None:
    r = _run_cli(*argv)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_cli_port_in_use_is_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = _run_cli("--id", "0", "--listen", f"tcp:127.0.0.1:{port}")
    assert r.returncode == 2 and "--listen" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.fixture
def autopilot_process():
    """``python -m sim.autopilot --id 6 --scenario paper.toml`` on a free port, speedup 4."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "6", "--scenario", str(PAPER),
                          "--listen", f"tcp:127.0.0.1:{port}", "--speedup", "4"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = p.stdout.readline()
        assert "listening on" in line, line
        yield port
    finally:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_pymavlink_mavutil_ground_station(autopilot_process: int) -> None:
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{autopilot_process}", source_system=255)
    try:
        hb = m.wait_heartbeat(timeout=5)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and m.flightmode == "STABILIZE"
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 100_000, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 242, 500_000, 0, 0, 0, 0, 0)
        home = m.recv_match(type="HOME_POSITION", blocking=True, timeout=5)
        assert home is not None and (home.latitude, home.longitude) == tuple(
            GeoFrame(-35.363261, 149.165230, 584.0).aoi_to_latlon_e7(30.0, 50.0))  # paper.toml UAV 6
        m.set_mode("GUIDED")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            m.arducopter_arm()
            ack = m.recv_match(type="COMMAND_ACK", condition="COMMAND_ACK.command==400", blocking=True, timeout=2)
            if ack is not None and ack.result == 0:
                break
            time.sleep(0.2)
        m.motors_armed_wait()
        assert m.flightmode == "GUIDED"
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10)
        ack = m.recv_match(type="COMMAND_ACK", condition="COMMAND_ACK.command==22", blocking=True, timeout=3)
        assert ack is not None and ack.result == 0
        pos = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            pos = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
            if pos is not None and pos.relative_alt > 9500:
                break
        assert pos is not None and pos.relative_alt > 9500
        lat, lon = GeoFrame(-35.363261, 149.165230, 584.0).aoi_to_latlon_e7(40.0, 60.0)
        m.mav.set_position_target_global_int_send(0, 1, 1, 6, 3576, lat, lon, 10.0, 0, 0, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            pos = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
            if pos is not None and abs(pos.lat - lat) < 20 and abs(pos.lon - lon) < 20:
                break
        assert abs(pos.lat - lat) < 20 and abs(pos.lon - lon) < 20
    finally:
        m.close()


def test_mavsdk_flies_the_simulated_autopilot(autopilot_process: int) -> None:
    """MAVSDK 4.x native binding (no mavsdk_server): connect, see it, position + home, arm, take off, go."""
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    # optional test dependency, imported after importorskip on purpose
    from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: PLC0415
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: PLC0415

    frame = GeoFrame(-35.363261, 149.165230, 584.0)

    async def fly() -> dict:
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        out: dict = {}
        async with mavsdk.Mavsdk(cfg) as drone:
            await drone.add_any_connection(f"tcpout://127.0.0.1:{autopilot_process}")
            system = await drone.first_autopilot(timeout_s=10.0)
            assert system is not None
            out["autopilot"] = await system.autopilot_type()
            tel, act = TelemetryAsync(system), ActionAsync(system)
            # ArduCopter streams nothing unasked (measured): MAVSDK has to ask for its rates
            await tel.set_rate_position(10.0)
            await tel.set_rate_home(2.0)
            async for p in tel.subscribe_position():
                if p.latitude_deg != 0:
                    break
            async for h in tel.subscribe_home():
                out["home"] = (h.latitude_deg, h.longitude_deg)
                break
            await act.set_takeoff_altitude(10.0)
            # as the recorded MAVSDK client did: "arm, then take off", retried. Arming in STABILIZE
            # passes before the EKF uses GPS, the switch to GUIDED inside takeoff() does not (measured)
            for attempt in range(40):
                try:
                    await act.arm()
                    await act.takeoff()
                    break
                except Exception:  # noqa: BLE001 - mavsdk's ActionError while the EKF settles
                    if attempt == 39:
                        raise
                    await asyncio.sleep(0.25)
            async for p in tel.subscribe_position():
                if p.relative_altitude_m > 9.0:
                    break
            lat, lon, _ = frame.aoi_to_wgs84(45.0, 60.0, 0.0)
            await act.goto_location(float(lat), float(lon), frame.alt_m + 10.0, 0.0)  # AMSL
            t0 = time.monotonic()
            async for p in tel.subscribe_position():
                x, y = frame.latlon_e7_to_aoi(round(p.latitude_deg * 1e7), round(p.longitude_deg * 1e7))
                if math.hypot(x - 45.0, y - 60.0) < 0.5 or time.monotonic() - t0 > 15:
                    out["end"] = (float(x), float(y), p.relative_altitude_m)
                    break
            out["mode"] = str(await tel.flight_mode())
        return out

    out = asyncio.run(asyncio.wait_for(fly(), 45.0))
    home = frame.aoi_to_wgs84(30.0, 50.0, 0.0)
    assert out["home"] == pytest.approx((home[0], home[1]), abs=1e-6)
    assert out["end"] == pytest.approx((45.0, 60.0, 10.0), abs=0.5)
    assert out["autopilot"] == mavsdk.Autopilot.ARDUPILOT  # from HEARTBEAT.autopilot 3

"""MAVSDK (native binding, as a ground station) drives the simulated ArduRover and flies the simulated PX4.

Real processes (``python -m sim.autopilot --personality ...``), real TCP / UDP on 127.0.0.1: the
calls the recorded MAVSDK sessions made against the real SITLs (arm, goto_location, hold;
set_takeoff_altitude, takeoff, goto_location, land) succeed here too, and MAVSDK sees the
autopilot type the real vehicles report.
"""

from __future__ import annotations

import asyncio
import math
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from protocol.frames import GeoFrame
from sim.autopilot.config import DEFAULT_ORIGIN
from tests.sim.autopilot.helpers import ROOT

pytestmark = pytest.mark.slow   # processes and a MAVSDK session each
FRAME = GeoFrame(*DEFAULT_ORIGIN)


def _free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_udp_base() -> int:
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = int(s.getsockname()[1])
        if base + 40 > 65535:
            continue
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, socket.socket(socket.AF_INET,
                                                                                       socket.SOCK_DGRAM) as b:
                a.bind(("127.0.0.1", base))
                b.bind(("127.0.0.1", base + 40))
            return base
        except OSError:
            continue
    raise AssertionError("no free UDP base port")


def _start(*argv: str) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "0", "--x-m", "30", "--y-m", "30", *argv],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert "listening" in (p.stdout.readline() if p.stdout else "")
    return p


@pytest.fixture
def rover_port() -> Iterator[int]:
    port = _free_tcp()
    p = _start("--personality", "ardurover", "--listen", f"tcp:127.0.0.1:{port}", "--speedup", "2")
    yield port
    p.terminate()
    p.wait(10)


@pytest.fixture
def px4_port() -> Iterator[int]:
    base = _free_udp_base()
    p = _start("--personality", "px4", "--instance", "0", "--udp-remote-base", str(base), "--speedup", "4")
    yield base
    p.terminate()
    p.wait(10)


async def _until(aiter, pred, timeout_s: float):
    t0 = time.monotonic()
    async for x in aiter:
        if pred(x) or time.monotonic() - t0 > timeout_s:
            return x
    return None


def _xy(p) -> tuple[float, float]:
    return FRAME.latlon_e7_to_aoi(round(p.latitude_deg * 1e7), round(p.longitude_deg * 1e7))


def test_mavsdk_drives_the_simulated_rover(rover_port: int) -> None:
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: PLC0415 (optional dependency)
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: PLC0415
    from mavsdk.plugins.telemetry import FlightMode  # noqa: PLC0415

    async def drive() -> dict:
        out: dict = {}
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        async with mavsdk.Mavsdk(cfg) as drone:
            await drone.add_any_connection(f"tcpout://127.0.0.1:{rover_port}")
            system = await drone.first_autopilot(timeout_s=10.0)
            assert system is not None
            out["autopilot"] = await system.autopilot_type()
            tel, act = TelemetryAsync(system), ActionAsync(system)
            # the rover streams position at 1 Hz unasked (measured): no set_rate_* needed
            await _until(tel.subscribe_position(), lambda p: p.latitude_deg != 0, 10.0)
            # as the recorded session: arm once the global position is ok. Armed earlier (in MANUAL), the
            # rover refuses GUIDED until its EKF uses GPS ("Flight mode change failed", measured)
            health = await _until(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_armable, 15.0)
            out["health"] = (health.is_global_position_ok, health.is_armable)
            for attempt in range(40):   # "Arm: Gyros inconsistent" for the first (scaled) seconds
                try:
                    await act.arm()
                    break
                except Exception:  # noqa: BLE001 - mavsdk's ActionError while the rover boots
                    if attempt == 39:
                        raise
                    await asyncio.sleep(0.25)
            lat, lon, _ = FRAME.aoi_to_wgs84(30.0, 45.0, 0.0)   # 15 m north
            await act.goto_location(float(lat), float(lon), FRAME.alt_m, 0.0)   # DO_SET_MODE 15 + DO_REPOSITION
            out["mode"] = await _until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
            end = await _until(tel.subscribe_position(), lambda p: math.hypot(*(a - b for a, b in
                                                                                 zip(_xy(p), (30.0, 45.0),
                                                                                     strict=True))) < 1.0, 25.0)
            out["end"] = _xy(end)
            await act.hold()
            await act.disarm()
            out["armed"] = await _until(tel.subscribe_armed(), lambda a: not a, 5.0)
        return out

    out = asyncio.run(asyncio.wait_for(drive(), 60.0))
    assert out["autopilot"] == mavsdk.Autopilot.ARDUPILOT and out["health"] == (True, True)
    assert out["mode"] == FlightMode.OFFBOARD                 # MAVSDK's name for the rover's GUIDED 15 (measured)
    assert out["end"] == pytest.approx((30.0, 45.0), abs=1.0)
    assert out["armed"] is False


def test_mavsdk_flies_the_simulated_px4(px4_port: int) -> None:
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: PLC0415 (optional dependency)
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: PLC0415

    async def fly() -> dict:
        out: dict = {}
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        async with mavsdk.Mavsdk(cfg) as drone:
            await drone.add_any_connection(f"udpin://127.0.0.1:{px4_port}")   # PX4 talks first (measured)
            system = await drone.first_autopilot(timeout_s=10.0)
            assert system is not None
            out["autopilot"] = await system.autopilot_type()
            tel, act = TelemetryAsync(system), ActionAsync(system)
            await _until(tel.subscribe_health(), lambda h: h.is_armable, 10.0)
            await act.set_takeoff_altitude(10.0)          # PARAM_SET MIS_TAKEOFF_ALT, REAL32 as its type
            out["takeoff_alt"] = await act.get_takeoff_altitude()
            await act.arm()
            await act.takeoff()                          # NAV_TAKEOFF with NaN: MIS_TAKEOFF_ALT
            top = await _until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 9.5, 30.0)
            out["climbed"] = top.relative_altitude_m
            lat, lon, _ = FRAME.aoi_to_wgs84(50.0, 30.0, 0.0)
            await act.goto_location(float(lat), float(lon), FRAME.alt_m + 10.0, 0.0)   # AMSL
            end = await _until(tel.subscribe_position(), lambda p: abs(_xy(p)[0] - 50.0) < 0.5, 30.0)
            out["end"] = (*_xy(end), end.relative_altitude_m)
            await act.land()
            out["armed"] = await _until(tel.subscribe_armed(), lambda a: not a, 40.0)
        return out

    out = asyncio.run(asyncio.wait_for(fly(), 90.0))
    assert out["autopilot"] == mavsdk.Autopilot.PX4
    assert out["takeoff_alt"] == pytest.approx(10.0)
    assert out["climbed"] > 9.5
    assert out["end"] == pytest.approx((50.0, 30.0, 10.0), abs=0.6)
    assert out["armed"] is False                                  # "Disarmed by landing"

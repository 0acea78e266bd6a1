"""Frames: AOI <-> WGS84 <-> local NED (protocol.frames)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import frames as geo
from protocol.frames import GeoFrame
from protocol.scenario import load

PAPER = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper.toml"

CMAC = GeoFrame(-35.363261, 149.165230, 584.0)


def test_origin_maps_to_itself() -> None:
    lat, lon, alt = CMAC.aoi_to_wgs84(0.0, 0.0, 0.0)
    assert (lat, lon, alt) == pytest.approx((CMAC.lat_deg, CMAC.lon_deg, CMAC.alt_m), abs=1e-9)
    assert CMAC.wgs84_to_aoi(CMAC.lat_deg, CMAC.lon_deg, CMAC.alt_m) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


def test_round_trip_to_the_centimetre_across_the_aoi() -> None:
    """The issue's acceptance test: every cell corner of the paper's AOI, through lat_int/lon_int."""
    sc = load(PAPER)
    frame = GeoFrame.from_origin(sc.aoi.origin)
    g = np.arange(0.0, sc.aoi.size_m + 1e-9, sc.aoi.cell_m)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    # exact floats: sub-micrometre
    lat, lon, h = frame.aoi_to_wgs84(x, y, 20.0)
    bx, by, balt = frame.wgs84_to_aoi(lat, lon, h)
    assert np.max(np.abs(bx - x)) < 1e-6 and np.max(np.abs(by - y)) < 1e-6 and np.max(np.abs(balt - 20.0)) < 1e-6
    # MAVLink integers (1e-7 degree): within a centimetre
    lat_e7, lon_e7 = frame.aoi_to_latlon_e7(x, y)
    assert lat_e7.dtype == np.int64
    bx, by = frame.latlon_e7_to_aoi(lat_e7, lon_e7)
    err = np.hypot(bx - x, by - y)
    assert np.max(err) < 0.01, np.max(err)


def test_against_meridian_and_parallel_arcs() -> None:
    """Independent: small offsets equal the radii of curvature times the angle."""
    lat0 = math.radians(CMAC.lat_deg)
    e2 = geo.WGS84_E2
    w = math.sqrt(1.0 - e2 * math.sin(lat0) ** 2)
    h = CMAC.alt_m                                      # the arcs run at the origin's height
    m_radius = geo.WGS84_A_M * (1.0 - e2) / w**3 + h   # meridian radius of curvature
    n_radius = geo.WGS84_A_M / w + h                    # prime vertical
    dlat = 1e-4  # degrees: ~11 m
    _, y, _ = CMAC.wgs84_to_aoi(CMAC.lat_deg + dlat, CMAC.lon_deg, CMAC.alt_m)
    assert y == pytest.approx(m_radius * math.radians(dlat), rel=1e-6)
    x, _, _ = CMAC.wgs84_to_aoi(CMAC.lat_deg, CMAC.lon_deg + dlat, CMAC.alt_m)
    assert x == pytest.approx(n_radius * math.cos(lat0) * math.radians(dlat), rel=1e-6)


def test_ecef_known_points() -> None:
    # equator / prime meridian at the ellipsoid: (a, 0, 0); the pole: (0, 0, b)
    assert geo.geodetic_to_ecef(0.0, 0.0, 0.0) == pytest.approx((geo.WGS84_A_M, 0.0, 0.0))
    assert geo.geodetic_to_ecef(90.0, 0.0, 0.0) == pytest.approx((0.0, 0.0, geo.WGS84_B_M), abs=1e-6)
    lat, lon, h = geo.ecef_to_geodetic(0.0, 0.0, geo.WGS84_B_M + 10.0)
    assert (lat, h) == pytest.approx((90.0, 10.0), abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(lat=st.floats(-80, 80), lon=st.floats(-179.9, 179.9), h=st.floats(-500, 9000))
def test_ecef_round_trip(lat: float, lon: float, h: float) -> None:
    back = geo.ecef_to_geodetic(*geo.geodetic_to_ecef(lat, lon, h))
    assert back[0] == pytest.approx(lat, abs=1e-9) and back[1] == pytest.approx(lon, abs=1e-9)
    assert back[2] == pytest.approx(h, abs=1e-5)


@settings(max_examples=100, deadline=None)
@given(lat=st.floats(-70, 70), lon=st.floats(-179, 179), x=st.floats(-2000, 2000), y=st.floats(-2000, 2000),
       alt=st.floats(0, 500))
def test_aoi_round_trip_anywhere(lat: float, lon: float, x: float, y: float, alt: float) -> None:
    f = GeoFrame(lat, lon, 100.0)
    bx, by, balt = f.wgs84_to_aoi(*f.aoi_to_wgs84(x, y, alt))
    assert (bx, by, balt) == pytest.approx((x, y, alt), abs=1e-5)


def test_ned_is_the_design_frame() -> None:
    # docs/architecture.md rule 4: north = y, east = x, down = -altitude
    assert geo.aoi_to_ned(3.0, 4.0, 20.0) == (4.0, 3.0, -20.0)
    # relative to an EKF origin (home) at AOI (30, 50)
    assert geo.aoi_to_ned(40.0, 60.0, 5.0, 30.0, 50.0) == (10.0, 10.0, -5.0)
    assert geo.ned_to_aoi(10.0, 10.0, -5.0, 30.0, 50.0) == (40.0, 60.0, 5.0)


@pytest.mark.parametrize("yaw_deg, heading_deg", [(0, 90), (90, 0), (180, -90), (270, 180), (45, 45)])
def test_heading_conversions(yaw_deg: float, heading_deg: float) -> None:
    h = geo.heading_ned_to_aoi(math.radians(yaw_deg))
    assert math.degrees(h) == pytest.approx(heading_deg)
    assert math.degrees(geo.heading_aoi_to_ned(h)) % 360 == pytest.approx(yaw_deg % 360)


def test_ardupilot_flat_earth_differs_by_a_known_fraction() -> None:
    """ArduPilot's sphere vs the ellipsoid: ~0.33 % long in the north at CMAC (documented)."""
    lat0, lon0 = CMAC.aoi_to_latlon_e7(0.0, 0.0)
    lat1, lon1 = CMAC.aoi_to_latlon_e7(100.0, 100.0)
    n, e = geo.ardupilot_offset_ne(lat0, lon0, lat1, lon1)
    assert n / 100.0 == pytest.approx(1.0033, abs=3e-4)
    assert e / 100.0 == pytest.approx(0.9989, abs=3e-4)

"""Coordinate frames of the contract: the AOI frame <-> WGS84 <-> local NED, through the scenario's origin.

docs/architecture.md rule 4: the AOI frame is x east, y north, metres, origin at the AOI's
south-west corner; MAVLink local NED is north = y, east = x, down = -altitude. The
scenario gives the geodetic origin (latitude, longitude, altitude AMSL) of the south-west
corner, so

    AOI (x_m, y_m, alt_m)  ==  ENU (east = x_m, north = y_m, up = alt_m) at the origin

and WGS84 follows through the exact ellipsoid: geodetic -> ECEF -> the local tangent
plane at the origin and back (no small-angle approximation, so the round trip is exact to
well below a millimetre anywhere in an AOI of a few kilometres).

Altitudes: ``alt_m`` in the AOI frame is height above the ground plane through the origin
(``origin.alt_m`` AMSL). MAVLink's ``GLOBAL_RELATIVE_ALT`` frames measure altitude above
*home*; a vehicle whose home is on the AOI's ground plane has the same number.

Note on ArduPilot's own arithmetic: ArduPilot turns latitude/longitude differences into
metres with a spherical flat-earth model (``LATLON_TO_M`` = 1.1131884502 cm per 1e-7
degree and cos(latitude) for longitude). Against the ellipsoid that is about 0.3 % long in
the north and 0.1 % in the east at 35 degrees of latitude (~30 cm over 100 m). The bridge
never mixes the two: it commands and reads *global* positions only (lat/lon in, lat/lon
out), so the AOI frame it reports is the true one, whatever an autopilot's local frame
says. :func:`ardupilot_offset_ne` reproduces ArduPilot's model for tests and comparisons.

Pure numpy, vectorised: every function takes scalars or arrays (broadcasting).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

#: a float for scalar input, a numpy array for array input (every function broadcasts)
Value = Any


class HasOrigin(Protocol):
    """Anything with a geodetic origin (e.g. :class:`protocol.scenario.GeoOrigin`)."""

    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def alt_m(self) -> float: ...

# WGS84 ellipsoid
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)          # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)        # second eccentricity squared

#: ArduPilot's LATLON_TO_M: metres per 1e-7 degree on its sphere (AP_Math/location.h).
ARDUPILOT_LATLON_TO_M = 0.011131884502145034


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike) -> tuple[Value, Value, Value]:
    """WGS84 geodetic (degrees, ellipsoidal height in metres) -> ECEF metres (x, y, z)."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(h_m, dtype=float)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)  # prime vertical radius of curvature
    x = (n + h) * cos_lat * np.cos(lon)
    y = (n + h) * cos_lat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return x, y, z


def ecef_to_geodetic(x: ArrayLike, y: ArrayLike, z: ArrayLike) -> tuple[Value, Value, Value]:
    """ECEF metres -> WGS84 geodetic (degrees, degrees, metres).

    Bowring's parametric start and three Newton refinements of the latitude: below a
    micrometre for any point within 10 km of the surface.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    z = np.asarray(z, dtype=float)
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    beta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)  # Bowring (1976) initial parametric latitude
    lat = np.arctan2(z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
                     p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3)
    for _ in range(3):
        sin_lat = np.sin(lat)
        n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
        lat = np.arctan2(z + WGS84_E2 * n * sin_lat, p)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    # height: the projection that stays well conditioned at every latitude
    h = p * cos_lat + z * sin_lat - WGS84_A_M**2 / n
    return np.degrees(lat), np.degrees(lon), h


@dataclass(frozen=True)
class GeoFrame:
    """The AOI frame anchored at a geodetic origin (its south-west corner).

    Parameters
    ----------
    lat_deg, lon_deg : float
        WGS84 latitude and longitude of the AOI origin.
    alt_m : float
        Altitude of the AOI ground plane (AMSL; treated as ellipsoidal height -- a constant
        offset that cancels in every round trip and in relative altitudes).

    >>> f = GeoFrame(-35.363261, 149.165230, 584.0)
    >>> lat, lon, amsl = f.aoi_to_wgs84(100.0, 100.0, 20.0)
    >>> x, y, alt = f.wgs84_to_aoi(lat, lon, amsl)
    >>> bool(abs(x - 100.0) < 1e-6 and abs(y - 100.0) < 1e-6 and abs(alt - 20.0) < 1e-6)
    True
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    @classmethod
    def from_origin(cls, origin: HasOrigin) -> GeoFrame:
        """From a :class:`protocol.scenario.GeoOrigin` (or anything with lat_deg/lon_deg/alt_m)."""
        return cls(float(origin.lat_deg), float(origin.lon_deg), float(origin.alt_m))

    # the rotation ECEF -> ENU at the origin, and the origin in ECEF
    def _rot(self) -> Value:
        lat, lon = np.radians(self.lat_deg), np.radians(self.lon_deg)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        return np.array([[-so, co, 0.0],
                         [-sl * co, -sl * so, cl],
                         [cl * co, cl * so, sl]])

    def _origin_ecef(self) -> Value:
        return np.array(geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m), dtype=float)

    def aoi_to_wgs84(self, x_m: ArrayLike, y_m: ArrayLike, alt_m: ArrayLike = 0.0) -> tuple[Value, Value, Value]:
        """AOI (x east, y north, alt above the ground plane) -> (lat_deg, lon_deg, alt AMSL m)."""
        x_m, y_m, alt_m = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float),
                                              np.asarray(alt_m, float))
        enu = np.stack([x_m, y_m, alt_m], axis=-1)
        ecef = enu @ self._rot() + self._origin_ecef()  # R^T applied row-wise
        lat, lon, h = ecef_to_geodetic(ecef[..., 0], ecef[..., 1], ecef[..., 2])
        return _squeeze(lat), _squeeze(lon), _squeeze(h)

    def wgs84_to_aoi(self, lat_deg: ArrayLike, lon_deg: ArrayLike,
                     alt_amsl_m: ArrayLike | None = None) -> tuple[Value, Value, Value]:
        """(lat_deg, lon_deg, alt AMSL) -> AOI (x_m, y_m, alt_m); alt defaults to the ground plane."""
        if alt_amsl_m is None:
            alt_amsl_m = self.alt_m
        ecef = np.stack(np.broadcast_arrays(*geodetic_to_ecef(lat_deg, lon_deg, alt_amsl_m)), axis=-1)
        enu = (ecef - self._origin_ecef()) @ self._rot().T
        return _squeeze(enu[..., 0]), _squeeze(enu[..., 1]), _squeeze(enu[..., 2])

    def aoi_to_latlon_e7(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[Value, Value]:
        """AOI (x, y) -> MAVLink ``lat_int``, ``lon_int`` (degrees * 1e7, rounded to int)."""
        lat, lon, _ = self.aoi_to_wgs84(x_m, y_m, 0.0)
        return _int_e7(lat), _int_e7(lon)

    def latlon_e7_to_aoi(self, lat_e7: ArrayLike, lon_e7: ArrayLike) -> tuple[Value, Value]:
        """MAVLink ``lat``, ``lon`` (degrees * 1e7) -> AOI (x_m, y_m) on the ground plane.

        The horizontal position is taken on the ground plane: a height error of h metres
        moves it by about h * 1.6e-7 times its distance from the origin (nanometres).
        """
        x, y, _ = self.wgs84_to_aoi(np.asarray(lat_e7, float) * 1e-7, np.asarray(lon_e7, float) * 1e-7)
        return x, y


def aoi_to_ned(x_m: ArrayLike, y_m: ArrayLike, alt_m: ArrayLike, ned_origin_x_m: float = 0.0,
               ned_origin_y_m: float = 0.0) -> tuple[Value, Value, Value]:
    """AOI -> local NED metres whose origin sits at AOI (ned_origin_x_m, ned_origin_y_m, 0).

    A vehicle's LOCAL_POSITION_NED is relative to its EKF origin (ArduCopter: home); pass
    that point's AOI coordinates to get the vehicle's own local frame.
    """
    n = np.asarray(y_m, float) - ned_origin_y_m
    e = np.asarray(x_m, float) - ned_origin_x_m
    d = -np.asarray(alt_m, float)
    return _squeeze(n), _squeeze(e), _squeeze(d)


def ned_to_aoi(n_m: ArrayLike, e_m: ArrayLike, d_m: ArrayLike, ned_origin_x_m: float = 0.0,
               ned_origin_y_m: float = 0.0) -> tuple[Value, Value, Value]:
    """Local NED (origin at AOI (ned_origin_x_m, ned_origin_y_m, 0)) -> AOI (x_m, y_m, alt_m)."""
    x = np.asarray(e_m, float) + ned_origin_x_m
    y = np.asarray(n_m, float) + ned_origin_y_m
    alt = -np.asarray(d_m, float)
    return _squeeze(x), _squeeze(y), _squeeze(alt)


def heading_ned_to_aoi(yaw_rad: ArrayLike) -> Value:
    """NED yaw (0 north, clockwise) -> AOI heading (0 east, counter-clockwise), in (-pi, pi]."""
    return _wrap(np.pi / 2.0 - np.asarray(yaw_rad, float))


def heading_aoi_to_ned(heading_rad: ArrayLike) -> Value:
    """AOI heading (0 east, counter-clockwise) -> NED yaw (0 north, clockwise), in (-pi, pi]."""
    return _wrap(np.pi / 2.0 - np.asarray(heading_rad, float))


def ardupilot_offset_ne(lat1_e7: ArrayLike, lon1_e7: ArrayLike, lat2_e7: ArrayLike,
                        lon2_e7: ArrayLike) -> tuple[Value, Value]:
    """North/east metres from point 1 to point 2 as ArduPilot computes them.

    ``Location::get_distance_NE``: dlat * LATLON_TO_M, dlon * LATLON_TO_M * cos(mean lat).
    For comparisons only; the bridge and the simulated autopilot use :class:`GeoFrame`.
    """
    lat1 = np.asarray(lat1_e7, float)
    lat2 = np.asarray(lat2_e7, float)
    scale = np.cos(np.radians((lat1 + lat2) * 0.5e-7))
    n = (lat2 - lat1) * ARDUPILOT_LATLON_TO_M
    e = _wrap_e7(np.asarray(lon2_e7, float) - np.asarray(lon1_e7, float)) * ARDUPILOT_LATLON_TO_M * scale
    return _squeeze(n), _squeeze(e)


def _wrap(a: Value) -> Value:
    return _squeeze(np.pi - np.mod(np.pi - a, 2.0 * np.pi))


def _wrap_e7(d: Value) -> Value:
    return np.mod(d + 1_800_000_000, 3_600_000_000) - 1_800_000_000


def _int_e7(deg: ArrayLike) -> Value:
    v = np.rint(np.asarray(deg, float) * 1e7).astype(np.int64)
    return int(v) if v.ndim == 0 else v


def _squeeze(a: ArrayLike) -> Value:
    a = np.asarray(a)
    return float(a) if a.ndim == 0 else a

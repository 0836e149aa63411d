"""Geodetic positions to and from the mission frame (NED about the mission's geodetic origin).

PX4 gives each vehicle a local NED frame about its own origin, so two vehicles' local positions cannot be
compared. Guardian converts every global position (WGS-84 latitude, longitude, altitude above mean sea level
as PX4 reports it) into one mission frame at the edge, through ECEF, so the conversion is exact at any
distance, not a flat-earth approximation. Vectorised over any leading axes; one sample given as floats (the
service's telemetry, every tick) takes the same formula on floats (``math``), without numpy's per-call cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

Geodetic = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
"""(lat_deg, lon_deg, alt_m AMSL), each of the same shape."""


def _ecef_xyz(lat_deg: Any, lon_deg: Any, alt_m: Any, xp: ModuleType) -> tuple[Any, Any, Any]:
    """WGS-84 geodetic (degrees, metres) to ECEF (x, y, z metres): the formula, once, for ``xp`` = numpy
    (arrays) or math (floats: the same operations in the same order, so the same values up to the last
    bit of ``sin``/``cos``/``sqrt``, which tests/test_frames.py bounds at 1 ulp)."""
    lat = xp.radians(lat_deg)
    lon = xp.radians(lon_deg)
    sin_lat = xp.sin(lat)
    prime_vertical_m = WGS84_A_M / xp.sqrt(1.0 - WGS84_E2 * (sin_lat * sin_lat))
    x = (prime_vertical_m + alt_m) * xp.cos(lat) * xp.cos(lon)
    y = (prime_vertical_m + alt_m) * xp.cos(lat) * xp.sin(lon)
    z = (prime_vertical_m * (1.0 - WGS84_E2) + alt_m) * sin_lat
    return x, y, z


def geodetic_to_ecef_m(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> NDArray[np.float64]:
    """WGS-84 geodetic (degrees, metres) to ECEF (metres), shape (..., 3)."""
    x, y, z = _ecef_xyz(
        np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float), np.asarray(alt_m, dtype=float), np
    )
    return np.stack([x, y, z], axis=-1)


def ecef_to_geodetic(ecef_m: ArrayLike) -> Geodetic:
    """ECEF (metres, shape (..., 3)) to WGS-84 (lat_deg, lon_deg, alt_m), by Bowring's method (sub-mm)."""
    ecef = np.asarray(ecef_m, dtype=float)
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    b_m = WGS84_A_M * (1.0 - WGS84_F)
    ep2 = (WGS84_A_M**2 - b_m**2) / b_m**2
    p = np.hypot(x, y)
    theta = np.arctan2(z * WGS84_A_M, p * b_m)
    lat = np.arctan2(z + ep2 * b_m * np.sin(theta) ** 3, p - WGS84_E2 * WGS84_A_M * np.cos(theta) ** 3)
    lon = np.arctan2(y, x)
    prime_vertical_m = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    alt = p / np.cos(lat) - prime_vertical_m
    return np.degrees(lat), np.degrees(lon), alt


@dataclass(frozen=True)
class MissionFrame:
    """NED about a geodetic origin: x north, y east, z down, metres."""

    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float
    # derived once (the service converts its position every tick): the origin in ECEF and the rotation
    _origin_ecef: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _ecef_to_ned: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _ecef_to_ned_t: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _origin_ecef_xyz: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rotation = self._rotation_ecef_to_ned()
        origin = self._origin_ecef_m()
        object.__setattr__(self, "_origin_ecef", origin)
        object.__setattr__(self, "_origin_ecef_xyz", tuple(origin.tolist()))
        object.__setattr__(self, "_ecef_to_ned", rotation)
        object.__setattr__(self, "_ecef_to_ned_t", rotation.T)

    def _rotation_ecef_to_ned(self) -> NDArray[np.float64]:
        lat = np.radians(self.origin_lat_deg)
        lon = np.radians(self.origin_lon_deg)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        return np.array(
            [
                [-sl * co, -sl * so, cl],
                [-so, co, 0.0],
                [-cl * co, -cl * so, -sl],
            ]
        )

    def _origin_ecef_m(self) -> NDArray[np.float64]:
        return geodetic_to_ecef_m(self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)

    def to_ned_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> NDArray[np.float64]:
        """Global position (deg, deg, m AMSL) to mission-frame NED (m), shape (..., 3)."""
        if isinstance(lat_deg, float) and isinstance(lon_deg, float) and isinstance(alt_m, float):
            # one sample: the formula on floats (the same values as the array path), then the same rotation
            x, y, z = _ecef_xyz(lat_deg, lon_deg, alt_m, math)
            ox, oy, oz = self._origin_ecef_xyz
            delta_ecef_m = np.array([x - ox, y - oy, z - oz])
        else:
            delta_ecef_m = geodetic_to_ecef_m(lat_deg, lon_deg, alt_m) - self._origin_ecef
        return delta_ecef_m @ self._ecef_to_ned_t

    def to_geodetic(self, position_ned_m: ArrayLike) -> Geodetic:
        """Mission-frame NED (m, shape (..., 3)) to global (lat_deg, lon_deg, alt_m AMSL)."""
        rotated_m = np.asarray(position_ned_m, dtype=float) @ self._ecef_to_ned
        ecef_m = rotated_m + self._origin_ecef
        return ecef_to_geodetic(ecef_m)

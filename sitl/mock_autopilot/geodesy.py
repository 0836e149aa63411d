"""Geodetic <-> local NED about a vehicle's home (pure): the local tangent plane PX4 uses for short ranges."""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class GeodeticPoint:
    """WGS-84 latitude/longitude in degrees, altitude above mean sea level in metres."""

    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float

    def __post_init__(self) -> None:
        for name, value, limit in (
            ("latitude_deg", self.latitude_deg, 90.0),
            ("longitude_deg", self.longitude_deg, 180.0),
            ("altitude_amsl_m", self.altitude_amsl_m, 10_000.0),
        ):
            if not (math.isfinite(value) and -limit <= value <= limit):
                raise ValueError(f"{name}: {value!r} is outside [-{limit}, {limit}]")

    @classmethod
    def parse(cls, text: str) -> GeodeticPoint:
        """Parse ``"LAT,LON,ALT"``; raise ValueError naming the bad value."""
        parts = text.split(",")
        if len(parts) != 3:
            raise ValueError(f"home: expected LAT,LON,ALT, got {text!r}")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"home: {text!r} is not three numbers") from None
        return cls(lat, lon, alt)


def ned_to_geodetic(origin: GeodeticPoint, north_m: float, east_m: float, down_m: float) -> GeodeticPoint:
    """Flat-earth projection about ``origin`` (metres-level accurate within a few km)."""
    lat0 = math.radians(origin.latitude_deg)
    lat = origin.latitude_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin.longitude_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(lat0)))
    return GeodeticPoint(lat, lon, origin.altitude_amsl_m - down_m)


def geodetic_to_ned(origin: GeodeticPoint, point: GeodeticPoint) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_geodetic`."""
    lat0 = math.radians(origin.latitude_deg)
    north = math.radians(point.latitude_deg - origin.latitude_deg) * EARTH_RADIUS_M
    east = math.radians(point.longitude_deg - origin.longitude_deg) * EARTH_RADIUS_M * math.cos(lat0)
    return north, east, origin.altitude_amsl_m - point.altitude_amsl_m

"""The mission frame: geodetic <-> NED about an origin."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from companion.flight.frames import MissionFrame, _ecef_xyz, geodetic_to_ecef_m

ZURICH = MissionFrame(47.3977, 8.5456, 488.0)


def test_origin_maps_to_zero() -> None:
    assert np.allclose(ZURICH.to_ned_m(47.3977, 8.5456, 488.0), 0.0, atol=1e-6)


def test_axes_point_north_east_down() -> None:
    north = ZURICH.to_ned_m(47.3977 + 1e-4, 8.5456, 488.0)
    east = ZURICH.to_ned_m(47.3977, 8.5456 + 1e-4, 488.0)
    up = ZURICH.to_ned_m(47.3977, 8.5456, 498.0)
    assert north[0] > 11.0 and abs(north[1]) < 1e-3  # 1e-4 deg of latitude is ~11.1 m
    assert east[1] > 7.0 and abs(east[0]) < 1e-3  # shorter by cos(latitude)
    assert np.allclose(up, [0.0, 0.0, -10.0], atol=1e-6)


def test_one_degree_of_latitude_is_the_wgs84_meridian_arc() -> None:
    frame = MissionFrame(0.0, 0.0, 0.0)
    # Meridian arc from 0 to 1 degree on WGS-84 is 110574.4 m; the chord is a few cm shorter.
    assert abs(np.linalg.norm(frame.to_ned_m(1.0, 0.0, 0.0)) - 110574.4) < 2.0


@given(
    north=st.floats(-5000, 5000), east=st.floats(-5000, 5000), down=st.floats(-500, 100),
    lat=st.floats(-80, 80), lon=st.floats(-179, 179),
)
def test_round_trip_is_sub_millimetre(north: float, east: float, down: float, lat: float, lon: float) -> None:
    frame = MissionFrame(lat, lon, 100.0)
    position_ned_m = np.array([north, east, down])
    back = frame.to_ned_m(*frame.to_geodetic(position_ned_m))
    assert np.allclose(back, position_ned_m, atol=1e-3)


def test_vectorised_over_leading_axes() -> None:
    lats = np.full((4, 2), 47.3977)
    out = ZURICH.to_ned_m(lats, np.full((4, 2), 8.5456), np.full((4, 2), 490.0))
    assert out.shape == (4, 2, 3)
    assert np.allclose(out[..., 2], -2.0)


@given(
    lat=st.floats(-89, 89), lon=st.floats(-180, 180), alt=st.floats(-500, 10_000),
    dlat=st.floats(-0.1, 0.1), dlon=st.floats(-0.1, 0.1),
)  # fmt: skip
def test_one_sample_of_floats_matches_the_array_path(
    lat: float, lon: float, alt: float, dlat: float, dlon: float
) -> None:
    """One sample given as floats takes the math path (the service, every tick): the same formula as the
    array path, so ECEF within 1 ulp (sin/cos/sqrt of libm against numpy's) and NED within what 1 ulp of
    ECEF (~1e-9 m) makes of it; on this machine's builds the two agree to the bit."""
    frame = MissionFrame(lat, lon, 100.0)
    point = (min(max(lat + dlat, -90.0), 90.0), lon + dlon, alt)
    np.testing.assert_array_max_ulp(
        np.array(_ecef_xyz(*point, math)), geodetic_to_ecef_m(*(np.array([v]) for v in point))[0], maxulp=1
    )
    one = frame.to_ned_m(*point)
    as_arrays = frame.to_ned_m(*(np.array([v]) for v in point))[0]
    assert isinstance(one, np.ndarray) and one.shape == (3,)
    np.testing.assert_allclose(one, as_arrays, rtol=0.0, atol=1e-8)
    np.testing.assert_allclose(frame.to_ned_m(*(np.float64(v) for v in point)), one, rtol=0.0, atol=1e-8)

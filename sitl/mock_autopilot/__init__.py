"""Mock PX4 autopilot (pymavlink, MAVLink 2) that MAVSDK 4 and plain pymavlink clients accept.

One job per module: ``dynamics`` (flight model, pure), ``commander`` (modes, arming, offboard rules,
failsafes; pure), ``params`` (PX4 parameters), ``telemetry`` (what is sent how often), ``faults``,
``endpoint`` (asyncio UDP + MAVLink), ``tlog`` (recorder), ``vehicle`` (one vehicle), ``fleet`` (several
vehicles on one event loop), ``geodesy`` (NED about home <-> WGS-84).

Start N vehicles in one process::

    async with MockFleet([VehicleConfig(instance=i) for i in range(n)], speed=1.0) as fleet:
        truth = fleet.vehicle(1).truth()          # system id 1 = instance 0
        fleet.vehicle(2).faults.deny_arming = True

Speed factor: see ``SPEED_LIMIT_NOTE`` (MAVSDK behaves up to x12; use <= x8 for margin).
"""

from sitl.mock_autopilot.commander import CommandResult, FlightMode, LandedState, ModeEvent
from sitl.mock_autopilot.dynamics import FlightLimits, Wind
from sitl.mock_autopilot.faults import Faults
from sitl.mock_autopilot.fleet import MockFleet
from sitl.mock_autopilot.geodesy import GeodeticPoint, geodetic_to_ned, ned_to_geodetic
from sitl.mock_autopilot.mavlink import mavlink2  # noqa: F401  (sets MAVLINK20=1 first)
from sitl.mock_autopilot.params import PX4_PARAMS, ParamError
from sitl.mock_autopilot.vehicle import PX4_SITL_HOME, MockVehicle, VehicleConfig, VehicleTruth

SPEED_LIMIT_NOTE = """\
Speed factor measured with MAVSDK 4.1 (benchmarks/bench_mock.py --section speed-limit, 2-core machine,
one vehicle): the whole mission (health, arm, takeoff, OFFBOARD 4 s, stop, land, auto-disarm) completes
with every telemetry rate within 5 % of nominal in vehicle time up to x12. At x16 it still completes but
ATTITUDE falls to ~45 Hz (-10 %, the 1 kHz real-time tick ceiling). At x24 OFFBOARD held only by MAVSDK's
own 20 Hz re-send fails safe: 1 / 20 Hz = 50 ms real > COM_OF_LOSS_T (1 s) / 24 = 42 ms. Rules: speed <
COM_OF_LOSS_T / 0.05 s for MAVSDK's re-send alone, the application must stream setpoints faster than 2 x
speed Hz (real) to satisfy PX4's > 2 Hz rule in vehicle time, and command timeouts (MAVSDK: 0.5 s x 4,
real time) stay real. Use <= x8 for margin on a loaded machine."""

__all__ = [
    "PX4_PARAMS",
    "PX4_SITL_HOME",
    "SPEED_LIMIT_NOTE",
    "CommandResult",
    "Faults",
    "FlightLimits",
    "FlightMode",
    "GeodeticPoint",
    "LandedState",
    "MockFleet",
    "MockVehicle",
    "ModeEvent",
    "ParamError",
    "VehicleConfig",
    "VehicleTruth",
    "Wind",
    "geodetic_to_ned",
    "ned_to_geodetic",
]

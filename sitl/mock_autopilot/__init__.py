"""Mock PX4 autopilot (pymavlink, MAVLink 2) that MAVSDK 4 and plain pymavlink clients accept.

One job per module: ``dynamics`` (flight model, pure), ``commander`` (modes, arming, offboard rules,
failsafes; pure), ``params`` (PX4 parameters), ``telemetry`` (what is sent how often), ``faults``,
``endpoint`` (asyncio UDP + MAVLink), ``tlog`` (recorder), ``vehicle`` (one vehicle), ``fleet`` (several
vehicles on one event loop), ``geodesy`` (NED about home <-> WGS-84).

Start N vehicles in one process::

    async with MockFleet([VehicleConfig(instance=i) for i in range(n)], speed=1.0) as fleet:
        truth = fleet.vehicle(1).truth()          # system id 1 = instance 0
        fleet.vehicle(2).faults.deny_arming = True

Speed factor: see ``SPEED_LIMIT_NOTE``.
"""

from sitl.mock_autopilot.commander import CommandResult, FlightMode, LandedState, ModeEvent
from sitl.mock_autopilot.dynamics import FlightLimits, Wind
from sitl.mock_autopilot.faults import Faults
from sitl.mock_autopilot.fleet import MockFleet
from sitl.mock_autopilot.geodesy import GeodeticPoint, geodetic_to_ned, ned_to_geodetic
from sitl.mock_autopilot.mavlink import mavlink2  # noqa: F401  (sets MAVLINK20=1 first)
from sitl.mock_autopilot.params import PX4_PARAMS, ParamError
from sitl.mock_autopilot.vehicle import PX4_SITL_HOME, MockVehicle, VehicleConfig, VehicleTruth

SPEED_LIMIT_NOTE = "not measured yet"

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

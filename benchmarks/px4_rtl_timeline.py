"""Print the mock's RTL-near-home timeline beside PX4's SITL log (docs/px4-fidelity.md, row 4).

Run: ``python benchmarks/px4_rtl_timeline.py``. The log figures are copied from PX4's SITL log
``takeoff_hold_rtl_land.ulg`` (PX4 v1.15 development build; pyulog's ``test/sample_px4_events.ulg``,
BSD-3-Clause): RTL at 22.1 s from 2.1 m, ground contact 27.44, maybe landed 27.80, landed 28.13,
disarmed 30.1 s.
"""

from __future__ import annotations

import asyncio

from sitl.mock_autopilot import FlightMode
from sitl.mock_autopilot.testing import manual_vehicle

LOG_RTL_S = 22.1
LOG = {"ground contact": 27.44, "maybe landed": 27.80, "landed": 28.13, "disarmed": 30.1}


async def main() -> None:
    async with manual_vehicle(params={"MIS_TAKEOFF_ALT": 2.1}) as pilot:
        pilot.take_off_and_hold()
        commander = pilot.vehicle.commander
        detector = commander.land_detector
        pilot.set_mode(FlightMode.RTL)
        t0, seen, touchdown = pilot.now_s, {}, None
        while commander.armed:
            pilot.step(0.01)
            if touchdown is None and pilot.vehicle.airframe.on_ground:
                touchdown = pilot.now_s - t0
            stages = (("ground contact", detector.ground_contact), ("maybe landed", detector.maybe_landed),
                      ("landed", detector.landed_))  # fmt: skip
            for name, stage in stages:
                if stage.state:
                    seen.setdefault(name, pilot.now_s - t0)
        seen["disarmed"] = pilot.now_s - t0
    print("seconds after the RTL command   mock    PX4 SITL log")
    print(f"touchdown                       {touchdown:5.2f}   (not logged; vz reaches 0 at ~5.3)")
    for name, log_s in LOG.items():
        print(f"{name:<31} {seen[name]:5.2f}   {log_s - LOG_RTL_S:5.2f}")


if __name__ == "__main__":
    asyncio.run(main())

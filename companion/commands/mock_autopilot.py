"""``guardian mock-autopilot``: run one or more mock PX4 vehicles until interrupted (SIGINT/SIGTERM).

Each ``--instance i`` is system id i+1 on PX4 SITL's offboard ports (binds 127.0.0.1:14580+i, sends to
127.0.0.1:14540+i; connect MAVSDK with ``udpin://0.0.0.0:14540+i``). Mode and arming changes are logged
one line each.
"""

from __future__ import annotations

import argparse
import sys

DEFAULT_SPACING_EAST_M = 5.0
MODE_CHOICES = (
    "HOLD", "POSCTL", "ALTCTL", "STABILIZED", "MANUAL", "RTL", "LAND", "OFFBOARD", "TAKEOFF", "MISSION",
)  # fmt: skip


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "mock-autopilot",
        help="run mock PX4 autopilots (MAVLink 2 over UDP on 127.0.0.1) until interrupted",
        description=__doc__,
    )
    p.add_argument("--instance", type=int, action="append", metavar="N",
                   help="PX4 SITL instance (system id N+1); repeat for several vehicles (default 0)")
    p.add_argument("--home", action="append", metavar="LAT,LON,ALT",
                   help="geodetic home, one per instance in order (missing ones: 5 m east of the last)")
    p.add_argument("--speed", type=float, default=1.0, help="clock speed factor (default 1)")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="drop a share P in and out")
    p.add_argument("--latency-ms", type=float, default=0.0, metavar="M", help="added one-way latency")
    p.add_argument("--jitter-ms", type=float, default=0.0, metavar="J", help="extra latency in [0, J]")
    p.add_argument("--tlog", metavar="FILE",
                   help="record a .tlog; with several instances FILE gets '.<system id>' before its suffix")
    p.add_argument("--remote-port-base", type=int, default=14540, help="client port = base + instance")
    p.add_argument("--bind-port-base", type=int, default=14580,
                   help="vehicle port = base + instance (0: any free port)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="PX4 param override")
    p.add_argument("--deny-arming", action="store_true", help="fault: pre-arm checks fail")
    p.add_argument("--reject-offboard", action="store_true", help="fault: OFFBOARD is denied")
    p.add_argument("--fail-at", type=float, metavar="S", help="fault: motors stop at S s (vehicle clock)")
    p.add_argument("--takeover-at", type=float, metavar="S", help="fault: pilot takes over at S s")
    p.add_argument("--takeover-mode", choices=("POSCTL", "HOLD"), default="POSCTL")
    p.add_argument("--battery", type=float, metavar="F", help="fault: battery level forced to F (0..1)")
    p.add_argument("--position-lost-at", type=float, metavar="S", help="fault: position estimate lost at S s")
    modes = ", ".join(MODE_CHOICES)
    p.add_argument("--rc", action="store_true", help="an RC link is present from boot (PX4 default: none)")
    p.add_argument("--rc-mode", metavar="MODE",
                   help=f"the RC mode switch's mode, applied at boot and at every RC regain ({modes})")
    p.add_argument("--rc-lost-at", type=float, metavar="S", help="fault: the RC link is lost at S s")
    p.add_argument("--rc-regained-at", type=float, metavar="S", help="fault: ... and comes back at S s")
    p.add_argument("--gcs-mode-at", type=float, metavar="S", help="fault: a GCS asks for --gcs-mode at S s")
    p.add_argument("--gcs-mode", default="HOLD", metavar="MODE",
                   help=f"the GCS's mode (default HOLD; {modes})")
    p.add_argument("--gcs-lost-at", type=float, metavar="S",
                   help="fault: the GCS's heartbeats stop reaching the vehicle at S s (NAV_DLL_ACT acts)")
    p.add_argument("--geofence-breach-at", type=float, metavar="S", help="fault: a geofence breach at S s")
    p.add_argument("--battery-low-at", type=float, metavar="S",
                   help="fault: the battery drops to --battery-low-level at S s")
    p.add_argument("--battery-low-level", type=float, default=0.06, metavar="F",
                   help="the level of --battery-low-at (default 0.06: below BAT_CRIT_THR)")
    p.add_argument("--battery-unknown", action="store_true", help="the battery level is not known (-1)")
    p.add_argument("--estimator-converge-s", type=float, default=0.0, metavar="S",
                   help="no global position and no home for S s after boot, as PX4's estimator (default 0)")
    p.add_argument("--serial-baud", type=int, metavar="BAUD",
                   help="scale the stream rates to a serial link of BAUD, as PX4 does (default: UDP)")
    p.add_argument("--temporarily-rejected", action="store_true",
                   help="answer refused arm / mode / takeoff TEMPORARILY_REJECTED, as PX4's Commander")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    try:
        configs, speed = build_configs(args)
    except ValueError as error:
        print(f"guardian mock-autopilot: {error}", file=sys.stderr)
        return 2
    return asyncio.run(_serve(configs, speed))


def build_configs(args: argparse.Namespace) -> tuple[list, float]:
    """Vehicle configs from the command line; ValueError naming the bad option."""
    from pathlib import Path

    from sitl.mock_autopilot import Faults, GeodeticPoint, VehicleConfig, ned_to_geodetic
    from sitl.mock_autopilot.vehicle import PX4_SITL_HOME

    instances = args.instance or [0]
    if len(set(instances)) != len(instances):
        raise ValueError(f"--instance: {instances} repeats an instance")
    homes = [GeodeticPoint.parse(h) for h in (args.home or [])]
    if len(homes) > len(instances):
        raise ValueError(f"--home: {len(homes)} homes for {len(instances)} instances")
    while len(homes) < len(instances):
        last = homes[-1] if homes else PX4_SITL_HOME
        homes.append(ned_to_geodetic(last, 0.0, DEFAULT_SPACING_EAST_M if homes else 0.0, 0.0))
    params = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--param: {item!r} is not NAME=NUMBER") from None
        if not sep:
            raise ValueError(f"--param: {item!r} is not NAME=NUMBER")
    configs = []
    for instance, home in zip(instances, homes, strict=True):
        faults = Faults(
            drop_in_fraction=args.drop,
            drop_out_fraction=args.drop,
            latency_s=args.latency_ms / 1000.0,
            jitter_s=args.jitter_ms / 1000.0,
            deny_arming=args.deny_arming,
            reject_offboard=args.reject_offboard,
            vehicle_failure_at_s=args.fail_at,
            takeover_at_s=args.takeover_at,
            takeover_mode=args.takeover_mode,
            battery_fraction=args.battery,
            position_lost_at_s=args.position_lost_at,
            rc_present=args.rc or args.rc_mode is not None,
            rc_mode=args.rc_mode,
            rc_lost_at_s=args.rc_lost_at,
            rc_regained_at_s=args.rc_regained_at,
            gcs_mode_at_s=args.gcs_mode_at,
            gcs_lost_at_s=args.gcs_lost_at,
            gcs_mode=args.gcs_mode,
            geofence_breach_at_s=args.geofence_breach_at,
            battery_low_at_s=args.battery_low_at,
            battery_low_fraction=args.battery_low_level,
            battery_unknown=args.battery_unknown,
        )
        tlog = None
        if args.tlog:
            path = Path(args.tlog)
            tlog = str(path if len(instances) == 1 else path.with_suffix(f".{instance + 1}{path.suffix}"))
        config = VehicleConfig(
            instance=instance,
            home=home,
            bind_port=0 if args.bind_port_base == 0 else args.bind_port_base + instance,
            remote_port=args.remote_port_base + instance,
            params=params,
            faults=faults,
            tlog_path=tlog,
            estimator_converge_s=args.estimator_converge_s,
            serial_baud=args.serial_baud,
            refusals_temporarily_rejected=args.temporarily_rejected,
        )
        configs.append(config)
    for name in ("remote_port_base", "bind_port_base"):
        base = getattr(args, name)
        if not 0 <= base <= 65535 - max(instances) or (name == "remote_port_base" and base == 0):
            raise ValueError(f"--{name.replace('_', '-')}: {base!r} is not a usable UDP port base")
    if not 0.0 < args.speed <= 1000.0:
        raise ValueError(f"--speed: {args.speed!r} is not in (0, 1000]")
    return configs, args.speed


async def _serve(configs: list, speed: float) -> int:
    import asyncio
    import logging
    import signal

    from sitl.mock_autopilot import MockFleet, ParamError

    log = logging.getLogger("sitl.mock_autopilot")
    try:
        fleet = MockFleet(configs, speed=speed)
    except (ValueError, ParamError) as error:
        print(f"guardian mock-autopilot: {error}", file=sys.stderr)
        return 2
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await fleet.start()
    except OSError as error:
        print(f"guardian mock-autopilot: cannot open UDP port: {error}", file=sys.stderr)
        return 1
    for v in fleet.vehicles:
        host, port = v.local_address
        log.info(
            "sys %d: listening on %s:%d, sending to %s:%d, home %.7f,%.7f,%.1f, speed x%g",
            v.system_id, host, port, v.config.remote_host, v.config.resolved_remote_port,
            v.config.home.latitude_deg, v.config.home.longitude_deg, v.config.home.altitude_amsl_m, speed,
        )
    try:
        await stop.wait()
    finally:
        await fleet.stop()
        log.info("mock autopilot stopped")
    return 0

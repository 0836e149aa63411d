"""A stand-in for ``guardian run`` in the dry run's tests (the contract's command line, nothing flown).

It binds the ports the contract gives it (autopilot, peer, range, Target 1), validates what arrives on the
range and Target-1 ports with the links' validator, answers the operator socket (state IDLE, then
PREFLIGHT after `start`) and writes a flight log whose ticks carry the link counters. It starts a child
process (``sleep``) in its process group, so a test can check the whole group is stopped. With
``--ignore-sigint`` it ignores SIGINT (the supervisor must escalate). With ``FAKE_FAIL_DRONE=N`` in
the environment, drone N's fake exits with status 4 two seconds after `start` (a service that fails).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time

from companion.flight.flightlog import FlightLog
from companion.links import load_keys, open_endpoint, peer_link_config, range_feed_config, target1_config
from companion.links.operator_socket import OperatorServer
from companion.mission import apply_overrides, parse_override


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", nargs="?")
    parser.add_argument("--mission")
    parser.add_argument("--drone", type=int)
    parser.add_argument("--autopilot")
    parser.add_argument("--key")
    parser.add_argument("--socket-dir")
    parser.add_argument("--log")
    parser.add_argument("--ground-listen")
    parser.add_argument("--operator-key")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--ignore-sigint", action="store_true")
    args = parser.parse_args()
    if args.ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    links = apply_overrides({}, [parse_override(o) for o in args.overrides]).get("links", {})
    return asyncio.run(serve(args, links))


async def serve(args: argparse.Namespace, links: dict) -> int:
    n = args.drone
    keys = load_keys(args.key)
    child = subprocess.Popen(["sleep", "600"])
    state = {"state": "IDLE"}

    class Control:
        def start(self):
            state["state"] = "PREFLIGHT"
            return dict(state)

        def abort(self):
            state["state"] = "ABORT"
            return dict(state)

        def engage(self):
            return dict(state)

        def status(self):
            return dict(state)

    ap_port = int(args.autopilot.rsplit(":", 1)[1])
    loop = asyncio.get_running_loop()
    ap_transport, _ = await loop.create_datagram_endpoint(
        asyncio.DatagramProtocol, local_addr=("127.0.0.1", ap_port)
    )
    peer = await open_endpoint(("127.0.0.1", links["peer_ports"][n - 1]), peer_link_config(keys, 3 - n))
    rng = await open_endpoint(("127.0.0.1", links["range_ports"][n - 1]), range_feed_config(keys, 100 + n))
    t1 = await open_endpoint(("127.0.0.1", links["target1_ports"][n - 1]), target1_config(keys, 200))
    server = OperatorServer(Control(), n, args.socket_dir)
    await server.start()
    log = FlightLog(args.log, {"fake": True})
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    if not args.ignore_sigint:
        loop.add_signal_handler(signal.SIGINT, stop.set)
    fail = os.environ.get("FAKE_FAIL_DRONE") == str(n)
    started_at: list[float] = []
    try:
        while not stop.is_set():
            if state["state"] != "IDLE" and not started_at:
                started_at.append(time.monotonic())
            if fail and started_at and time.monotonic() - started_at[0] > 2.0:
                print("guardian run: drone 1: failed on purpose (test)", file=sys.stderr, flush=True)
                return 4
            log.tick(
                {
                    "t_s": time.time(),
                    "state": state["state"],
                    "links": {"peer": peer.counters(), "range": rng.counters(), "target1": t1.counters()},
                }
            )
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.1)
    finally:
        log.close()
        await server.close()
        for endpoint in (peer, rng, t1):
            endpoint.close()
        ap_transport.close()
        child.terminate()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Separation and hits of two guardians' cores on lossy, stale views of each other (``sitl.sim.two_cores``).

Each case is a Target-2 path; each cell runs ``--seeds`` seeds at one packet-loss fraction, with and
without the service's peer-separation guard (``companion.core.peer_separation``), on ``missions/dryrun.toml``
(``--set`` overrides). Printed per cell: the closest approach of the two vehicles over all seeds, the lowest
height, hits / runs and the guard's ticks.

    python benchmarks/separation_two_cores.py --seeds 12 --loss 0,0.1,0.3
"""

from __future__ import annotations

import argparse
import time

from companion.mission import load_mission
from sitl.sim.two_cores import parked, run_two_cores, straight

CASES = {
    "parked under the floor": (parked([10.0, 3.0, -2.0]), 1200),
    "parked 5 m high": (parked([10.0, 3.0, -5.0]), 1200),
    "straight to 2 m (NE)": (straight([40.0, 20.0, -15.0], 1.5, [0.0, 0.0, -2.0]), 1200),
    "straight to 2 m (NW)": (straight([-30.0, 25.0, -12.0], 1.5, [0.0, 0.0, -2.0]), 1200),
    "straight to 4 m (SE)": (straight([45.0, -20.0, -20.0], 1.5, [0.0, 0.0, -4.0]), 1200),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--loss", default="0,0.1,0.3", help="comma-separated packet-loss fractions")
    ap.add_argument("--set", action="append", default=[], metavar="dotted.key=value")
    a = ap.parse_args(argv)
    mission = load_mission("dryrun", a.set)
    start = time.monotonic()
    head = f"{'loss':>4} {'case':24} {'guard':5} {'closest m':>9} {'lowest m':>8} {'hits':>7}"
    head += f" {'guard ticks':>11}"
    print(head)
    for loss in (float(x) for x in a.loss.split(",")):
        for name, (path, steps) in CASES.items():
            for guard in (False, True):
                runs = [
                    run_two_cores(mission, path, steps=steps, seed=s, loss_fraction=loss, peer_guard=guard)
                    for s in range(a.seeds)
                ]
                hits = sum(r.hit_s is not None for r in runs)
                closest = min(r.closest_m for r in runs)
                lowest = min(r.lowest_m for r in runs)
                print(
                    f"{loss:4.1f} {name:24} {'on' if guard else 'off':5} {closest:9.2f} {lowest:8.2f} "
                    f"{hits:>3}/{len(runs):<3} {sum(r.guard_ticks for r in runs):11d}",
                    flush=True,
                )
    print(f"wall time {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Kernel receive timestamps of UDP datagrams (Linux ``SIOCGSTAMPNS``), for latency measurement.

After a datagram has been read from a socket, ``kernel_receive_wall_s(fd)`` returns the time (CLOCK_REALTIME,
s) at which the kernel received it: on loopback, the moment the sender's ``sendto`` put it on the wire,
before any scheduling of the reader. The first call on a socket turns the stamping on and returns nan, as
does any call where the platform has no such ioctl. asyncio reads one datagram per ``datagram_received``,
so calling it from there stamps exactly that datagram. One syscall (~1 µs).
"""

from __future__ import annotations

import math
import struct

try:
    import fcntl
except ImportError:  # not POSIX: no kernel timestamps
    fcntl = None  # type: ignore[assignment]

SIOCGSTAMPNS = 0x8907  # Linux <asm-generic/sockios.h>: struct timespec of the last datagram read
_TIMESPEC = struct.Struct("qq")


def kernel_receive_wall_s(fd: int) -> float:
    """The kernel receive time (wall clock, s) of the datagram just read from ``fd``; nan if unavailable."""
    if fcntl is None or fd < 0:
        return math.nan
    try:
        sec, nsec = _TIMESPEC.unpack(fcntl.ioctl(fd, SIOCGSTAMPNS, bytes(_TIMESPEC.size)))
    except OSError:  # ENOENT before the first stamped datagram; ENOTTY etc. off Linux
        return math.nan
    return sec + nsec * 1e-9

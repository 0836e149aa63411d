"""pymavlink's MAVLink 2 'common' dialect, imported the one way the mock uses it.

``MAVLINK20=1`` is set before pymavlink is imported so that ``mavutil`` connections opened by callers in
the same process (tests, tools) speak MAVLink 2 as well; with v1 MAVSDK's COMMAND_ACK handling breaks.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["mavlink2"]

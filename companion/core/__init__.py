"""The pure, batched core: no I/O, no asyncio, no sockets, no MAVSDK.

The control step (:mod:`companion.core.step`) and its parts (estimators, zones, encirclement, safety
filter, peer separation) and the mission state machine (:mod:`companion.core.statemachine`). Every
function takes arrays of scenarios (a batch) and returns new values; the flight service runs a batch of
one, the Monte Carlo thousands. It imports only :mod:`companion.mission` from outside itself.
"""

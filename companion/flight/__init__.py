"""The asyncio flight service around the core: the autopilot adapter (MAVSDK), the vehicle commander and
its setpoint watchdog, telemetry caches, frames, input checks, range alignment and the flight log.

It imports the core, the links and the mission; nothing above it (operator tools, CLI) and nothing of
``sitl``.
"""

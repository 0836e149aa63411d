"""The horizontal trajectory PX4 flies in its auto modes (Hold, Land, RTL): pure arithmetic, no I/O.

PX4's ``FlightTaskAuto`` (src/modules/flight_mode_manager/tasks/Auto/FlightTaskAuto.cpp) does not hand the
position controller a bare target: ``PositionSmoothing`` (src/lib/motion_planning/PositionSmoothing.cpp,
``VelocitySmoothing`` per axis) generates a jerk-limited setpoint (MPC_JERK_AUTO) with the acceleration
limited to MPC_ACC_HOR and the speed to MPC_XY_CRUISE, braking on a curve that reaches the target at rest
(``math::trajectory::computeMaxSpeedFromDistance``, src/lib/mathlib/math/TrajMath.hpp), initialised from
the vehicle's current position, velocity and acceleration when the task activates. ``PositionControl``
then flies its position and velocity: velocity setpoint = feed-forward + MPC_XY_P x position error
(``PositionControl::_positionControl``). :class:`AutoTrajectory` is that generator, simplified to one
vector: the speed toward the target follows the jerk-limited braking curve (and, the last metres, a
linear approach), the velocity tracks it within MPC_ACC_HOR, easing into a higher wanted speed (the
acceleration itself is not jerk-limited: a simplification). ``PositionControl`` also takes the
acceleration as a feed-forward; the mock's airframe takes a velocity only, so the guidance adds the
acceleration times the PID's lag (:data:`ACCEL_FEED_FORWARD_S`) to the velocity instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FINAL_GAIN_PER_S = 2.0  # the last metres: speed = gain x distance
ACCEL_FEED_FORWARD_S = 0.6  # ~ sitl.multicopter.model.velocity_step_lag_s with the default PID gains
SPEED_UP_EASE_S = 1.0  # speeding up: the velocity nears the wanted one with this time constant
SETTLED_M = 1e-3  # closer than this and slower than SETTLED_M per second: at the target


def braking_speed_m_s(distance_m: float, accel_m_s2: float, jerk_m_s3: float) -> float:
    """The fastest speed from which a jerk-limited stop (deceleration from 0 to accel_m_s2 at jerk_m_s3,
    then constant) ends within ``distance_m``: d = v^2 / 2a + v a / 2j solved for v (like
    computeMaxSpeedFromDistance with a zero final speed)."""
    if distance_m <= 0.0:
        return 0.0
    c = accel_m_s2 / (2.0 * jerk_m_s3)
    return accel_m_s2 * (-c + math.sqrt(c * c + 2.0 * distance_m / accel_m_s2))


def _clip_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector if norm <= limit or norm == 0.0 else vector * (limit / norm)


@dataclass
class AutoTrajectory:
    """A horizontal (north, east) jerk-limited setpoint: position, velocity, acceleration at ``time_s``."""

    position_m: np.ndarray = field(default_factory=lambda: np.zeros(2))
    velocity_m_s: np.ndarray = field(default_factory=lambda: np.zeros(2))
    acceleration_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(2))
    time_s: float = 0.0

    @staticmethod
    def start(
        position_m: np.ndarray, velocity_m_s: np.ndarray, acceleration_m_s2: np.ndarray, time_s: float
    ) -> AutoTrajectory:
        """PositionSmoothing::reset: from the vehicle's current horizontal state."""
        return AutoTrajectory(
            np.array(position_m[:2], dtype=float), np.array(velocity_m_s[:2], dtype=float),
            np.array(acceleration_m_s2[:2], dtype=float), time_s,
        )

    def advance(
        self, target_m: np.ndarray, time_s: float, cruise_m_s: float, accel_m_s2: float, jerk_m_s3: float,
        step_s: float = 0.01,
    ) -> None:
        """Fly the setpoint toward ``target_m`` (north, east) up to ``time_s`` in steps of at most step_s."""
        remaining = time_s - self.time_s
        steps = math.ceil(remaining / step_s - 1e-9) if remaining > 0.0 else 0
        target = np.asarray(target_m[:2], dtype=float)
        for _ in range(steps):
            self._step(target, remaining / steps, cruise_m_s, accel_m_s2, jerk_m_s3)
        self.time_s = max(self.time_s, time_s)

    def _step(self, target: np.ndarray, dt: float, cruise: float, accel: float, jerk: float) -> None:
        error = target - self.position_m
        distance = float(np.linalg.norm(error))
        if distance < SETTLED_M and float(np.linalg.norm(self.velocity_m_s)) < SETTLED_M:
            self.position_m, self.velocity_m_s, self.acceleration_m_s2 = target.copy(), 0 * error, 0 * error
            return
        speed = min(cruise, braking_speed_m_s(distance, accel, jerk), FINAL_GAIN_PER_S * distance)
        wanted_velocity = error / distance * speed if distance > 0.0 else 0 * error
        gap = float(np.linalg.norm(wanted_velocity - self.velocity_m_s))
        # speeding up, ease into the wanted speed (VelocitySmoothing's jerk-limited end of the ramp; the PID
        # airframe overshoots a sharp one); braking, the full MPC_ACC_HOR (the braking curve allows for it)
        speeding_up = speed > float(np.linalg.norm(self.velocity_m_s))
        limit = min(accel, gap / SPEED_UP_EASE_S) if speeding_up else accel
        change = _clip_norm(wanted_velocity - self.velocity_m_s, limit * dt)
        self.acceleration_m_s2 = change / dt
        self.velocity_m_s = self.velocity_m_s + change
        self.position_m = self.position_m + self.velocity_m_s * dt

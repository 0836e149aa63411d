"""The dry run's world in real time: Target 1 and Target 2 (``sitl.world.model``, batch of one), the hit rule
and Target 2's fall. Pure: the caller passes the time step and the guardians' true positions.

Before the story starts (the guardians are still on the ground or climbing) both targets wait at their
start positions; ``start_story()`` sets the story clock to 0, as at the start of a ``guardian sim`` run.
A hit (a guardian within the mission's capture radius of Target 2) stops Target 2: it falls freely to
the ground (Target 1's ground height) and gives no more range returns.

Re-spawn (``sim.target2_respawn_s`` > 0; 0, the default, never): that long after each hit a new Target 2
starts its attack, from ``target2.start_ned_m`` moved with Target 1 (the start's offset from Target 1's
start, about Target 1's current position, so every attack comes from the same side at the same range)
plus the mission's ``start_jitter_m``. The fallen one is gone; the sensors see the new one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.mission import Mission, Target1Section
from sitl.world.model import Target2State, make_target2, step_target2, target1_position_ned_m

GRAVITY_M_S2 = 9.80665


def target1_velocity_ned_m_s(cfg: Target1Section, time_s: float) -> np.ndarray:
    """Target 1's velocity on its arc at ``time_s`` (derivative of ``target1_position_ned_m``), (3,)."""
    psi = math.radians(cfg.heading_deg) + math.radians(cfg.turn_rate_deg_s) * time_s
    return np.array([cfg.speed_m_s * math.cos(psi), cfg.speed_m_s * math.sin(psi), 0.0])


def first_hit(guardians_ned_m: np.ndarray, target2_ned_m: np.ndarray, capture_radius_m: float) -> int | None:
    """The guardian (1-based) closest to Target 2 if it is within ``capture_radius_m``, else None."""
    distances = np.linalg.norm(np.asarray(guardians_ned_m, dtype=float) - target2_ned_m, axis=-1)
    nearest = int(np.argmin(distances))
    return nearest + 1 if distances[nearest] <= capture_radius_m else None


@dataclass(frozen=True)
class Hit:
    guardian: int
    story_time_s: float
    target2_ned_m: tuple[float, float, float]
    target2_to_target1_m: float  # distance to Target 1's virtual point (h above it), as in guardian sim
    inside_z1: bool


class Scene:
    """Target 1, Target 2 and the hit rule; ``step`` once per world tick."""

    def __init__(self, mission: Mission, rng: np.random.Generator) -> None:
        self.mission = mission
        self.rng = rng
        self.story_time_s: float | None = None  # None: the story has not started
        self.target2: Target2State = make_target2(mission.target2, 1, rng)
        self.target1_ned_m = target1_position_ned_m(mission.target1, 0.0, 1)[0]
        self.target1_velocity_ned_m_s = np.zeros(3)
        self.hit: Hit | None = None  # the current Target 2's hit (None while it flies)
        self.hits: list[Hit] = []  # every hit, in order
        self.attacks = 1  # Target 2s launched so far (1 + re-spawns)
        self.fall_speed_m_s = 0.0
        self.ground_z_m = float(mission.target1.start_ned_m[2])

    @property
    def target2_ned_m(self) -> np.ndarray:
        return self.target2.position_ned_m[0]

    @property
    def target2_velocity_ned_m_s(self) -> np.ndarray:
        return self.target2.velocity_ned_m_s[0]

    @property
    def target2_returns(self) -> bool:
        """False once Target 2 has been hit: the sensors see nothing any more."""
        return self.hit is None

    def virtual_point_ned_m(self) -> np.ndarray:
        """Target 1's virtual point, h above it (the centre of the protect orbit and of the zones)."""
        return self.target1_ned_m - np.array([0.0, 0.0, self.mission.control.height_above_target1_m])

    def target2_to_target1_m(self) -> float:
        return float(np.linalg.norm(self.target2_ned_m - self.virtual_point_ned_m()))

    def start_story(self) -> None:
        if self.story_time_s is None:
            self.story_time_s = 0.0

    def step(self, dt_s: float, guardians_ned_m: np.ndarray) -> Hit | None:
        """Advance by ``dt_s``; returns the Hit when it happens on this step (once)."""
        if self.story_time_s is None or dt_s <= 0.0:
            return None
        t = self.story_time_s
        respawn_s = self.mission.sim.target2_respawn_s
        if self.hit is not None and respawn_s > 0.0 and t - self.hit.story_time_s >= respawn_s:
            self._respawn()
        if self.hit is None:
            self.target2 = step_target2(
                self.mission.target2, self.target2, self.target1_ned_m[None, :], t, dt_s, self.rng
            )
        else:
            self._fall(dt_s)
        t += dt_s
        self.story_time_s = t
        self.target1_ned_m = target1_position_ned_m(self.mission.target1, t, 1)[0]
        self.target1_velocity_ned_m_s = target1_velocity_ned_m_s(self.mission.target1, t)
        if self.hit is None:
            who = first_hit(guardians_ned_m, self.target2_ned_m, self.mission.sim.capture_radius_m)
            if who is not None:
                d12 = self.target2_to_target1_m()
                self.hit = Hit(
                    guardian=who,
                    story_time_s=t,
                    target2_ned_m=tuple(float(x) for x in self.target2_ned_m),
                    target2_to_target1_m=d12,
                    inside_z1=d12 < self.mission.zones.z1_m,
                )
                self.hits.append(self.hit)
                return self.hit
        return None

    def _respawn(self) -> None:
        """A new Target 2 from the mission's start moved with Target 1 (see the module doc)."""
        fresh = make_target2(self.mission.target2, 1, self.rng)
        moved_m = self.target1_ned_m - np.asarray(self.mission.target1.start_ned_m, dtype=float)
        self.target2 = replace(fresh, position_ned_m=fresh.position_ned_m + moved_m[None, :])
        self.hit = None
        self.fall_speed_m_s = 0.0
        self.attacks += 1

    def _fall(self, dt_s: float) -> None:
        """Free fall from where it was hit down to the ground, then rest."""
        position = self.target2_ned_m.copy()
        if position[2] >= self.ground_z_m:
            velocity = np.zeros(3)
        else:
            self.fall_speed_m_s += GRAVITY_M_S2 * dt_s
            position[2] = min(self.ground_z_m, position[2] + self.fall_speed_m_s * dt_s)
            velocity = np.array([0.0, 0.0, self.fall_speed_m_s if position[2] < self.ground_z_m else 0.0])
        self.target2 = replace(
            self.target2, position_ned_m=position[None, :], velocity_ned_m_s=velocity[None, :]
        )

"""Everything that stands in for the world: mock PX4 autopilot, world model, simulators."""

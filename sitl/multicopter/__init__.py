"""One multicopter flight model for the simulator and the mock autopilot: PX4's velocity controller
(``params``: PX4's parameters by name; ``model``: controller and airframe, vectorised over a batch)."""

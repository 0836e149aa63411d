"""The world the guardians fly in: Target 1, Target 2 and the range sensor (:mod:`sitl.world.model`), the
scripted world for tests and benchmarks (:mod:`sitl.world.scripted`), and the feeder for PX4 SITL
(:mod:`sitl.world.px4_feed`)."""

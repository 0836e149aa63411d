"""`guardian dry-run`: the whole mission on one machine (see docs/dry-run.md).

One job per module:

- ``keyfile``    a fresh 0600 link key per run
- ``ports``      free loopback ports for every endpoint, and the ``--set links...`` the services get
- ``scene``      Target 1 and Target 2 in real time (``sitl.world.model``), the hit rule, Target 2's fall
- ``feeds``      range sensors (one per guardian) and the Target-1 broadcast: signed datagrams
- ``relay``      the peer link through the world (so link faults can drop it)
- ``faults``     the named ``--fault`` plans and the safe state each must end in
- ``supervisor`` the ``guardian run`` processes (own process groups) and operator commands
- ``logfollow``  reading the services' flight logs while they grow
- ``report``     the end report's maths (pure) and its text
- ``plot``       the figure
- ``run``        the orchestration: world + mocks + services, live progress, shutdown
"""

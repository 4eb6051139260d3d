"""Zenoh bus: every key expression (:mod:`~coordinator.bus.keys`), the versioned compact codec
(:mod:`~coordinator.bus.codec`), Zenoh's configuration and raw session
(:mod:`~coordinator.bus.zconfig`), the receive side (:mod:`~coordinator.bus.subscription`:
latest-wins subscribers that hop to asyncio, liveliness watches) and the bus on a session
(:mod:`~coordinator.bus.session`: publishers, liveliness tokens, the snapshot queryable).

Import the submodules directly (``from coordinator.bus.session import open_bus``): the package
itself imports nothing, so ``coordinator.bus.keys`` and ``.codec`` load without Zenoh.
"""

"""Zenoh bus: every key expression (:mod:`~coordinator.bus.keys`), the versioned compact codec
(:mod:`~coordinator.bus.codec`) and the session (:mod:`~coordinator.bus.session`: publishers,
latest-wins subscribers that hop to asyncio, liveliness, the snapshot queryable).

Import the submodules directly (``from coordinator.bus.session import open_bus``): the package
itself imports nothing, so ``coordinator.bus.keys`` and ``.codec`` load without Zenoh.
"""

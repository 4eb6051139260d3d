"""The runtime: the only layer that owns asyncio tasks (agents, supervisor, recorder)."""

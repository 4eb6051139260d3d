"""Embedded default swarm and mission for `formup demo` with no arguments (importlib.resources)."""

"""Scriptable missions (#5): step types, mission files, reference specs.

:mod:`coordinator.mission.steps` (the step dataclasses, command round trip, swarm checks),
:mod:`coordinator.mission.references` (reference specs), :mod:`coordinator.mission.file`
(``configs/missions/*.toml``). The Python API is :mod:`coordinator.mission.api`.
"""

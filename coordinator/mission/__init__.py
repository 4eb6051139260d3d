"""Scriptable missions: step kinds, the step interpreter, mission files, reference specs.

:mod:`coordinator.mission.steps` is the step registry (every kind, the command round trip, the
swarm checks); the kinds are :mod:`~coordinator.mission.flight`,
:mod:`~coordinator.mission.plansteps` and :mod:`~coordinator.mission.motion` over the base
:mod:`~coordinator.mission.base`. :mod:`coordinator.mission.interpreter` runs a step list on a
:class:`~coordinator.mission.port.SwarmPort`; :mod:`coordinator.mission.references` checks and
builds reference specs; :mod:`coordinator.mission.file` reads ``configs/missions/*.toml``. The
Python API is :mod:`coordinator.mission.api`.
"""

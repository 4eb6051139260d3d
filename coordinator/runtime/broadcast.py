"""The ``apply`` broadcast: a plan change or flight command that every process carries out.

The coordinator's executor applies a step's effect on the swarm (``form``, ``topology``, ``law``,
``leader``: the plan, the same in every process; ``arm``, ``takeoff``, ``land``, ``disarm``: each
process's own vehicles) by publishing one ``apply`` command on ``formup/<swarm>/mission/command``
and carrying it out at once itself; every other process carries it out when it arrives. A
process other than the coordinator reports its own failure in its output and goes on; on the
coordinator the failure fails the step.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

from coordinator.bus.codec import CommandMsg
from coordinator.bus.session import Bus
from coordinator.errors import FormupError
from coordinator.mission.steps import FLIGHT_COMMANDS, PLAN_COMMANDS, from_command
from coordinator.runtime.clock import Clock
from coordinator.runtime.plan import Plan
from coordinator.runtime.vehicles import Fleet


class ApplyBroadcast:
    """Sends and carries out ``apply`` commands for this process (``process_id``)."""

    def __init__(
        self,
        bus: Bus,
        process_id: str,
        ids: Sequence[str],
        plan: Plan,
        clock: Clock,
        fleet: Fleet,
        say: Callable[[str], None],
        is_coordinator: Callable[[], bool],
        plan_changed: Callable[[], None],
    ) -> None:
        self.bus = bus
        self.process_id = process_id
        self.ids = list(ids)
        self.plan = plan
        self.clock = clock
        self.fleet = fleet
        self.say = say
        self.is_coordinator = is_coordinator
        self.plan_changed = plan_changed

    async def send(self, command: str, args: Mapping[str, Any]) -> None:
        """Broadcast ``command`` to every process and carry it out here."""
        with contextlib.suppress(FormupError):
            self.bus.publish_command(
                CommandMsg(
                    "apply",
                    f"{self.process_id}-{command}",
                    {"command": command, "args": dict(args)},
                    self.process_id,
                    self.clock.now_s(),
                )
            )
        await self.local(command, args)

    def on_command(self, msg: CommandMsg) -> bool:
        """Carry out another process's ``apply`` (True: ``msg`` was one)."""
        if msg.command != "apply":
            return False
        if msg.source != self.process_id:
            asyncio.get_running_loop().create_task(
                self.local(str(msg.args.get("command")), msg.args.get("args", {}))
            )
        return True

    async def local(self, command: str, args: Mapping[str, Any]) -> None:
        """Carry out ``command`` here (raises on the coordinator only)."""
        try:
            if command in PLAN_COMMANDS:
                apply_to_plan(self.plan, len(self.ids), self.ids, command, args, self.clock.now_s())
                self.plan_changed()
                self.say(f"plan: {command} {dict(args)}")
            elif command in FLIGHT_COMMANDS:
                if command == "takeoff":
                    alt = float(args["altitude_m"])
                    self.plan.set_settings(replace(self.plan.settings, altitude_m=alt))
                await self.fleet.command(command, dict(args))
        except FormupError as exc:
            self.say(f"{command}: {exc}")
            if not self.is_coordinator():
                return
            raise


def apply_to_plan(plan: Any, n: int, ids: list[str], command: str, args: Mapping[str, Any],
                  now_s: float) -> None:  # fmt: skip
    """Apply a plan change (form, topology, law, leader) to ``plan``: the same in every process
    (the step's own :meth:`~coordinator.mission.steps.StepBase.apply_to_plan`).

    Raises :class:`FormupError` if the change is invalid for this swarm (the coordinator checks
    before it broadcasts, so a follower process raising here means mismatched swarm files).
    """
    if command not in PLAN_COMMANDS:
        raise FormupError(f"not a plan command: {command}")
    from_command(command, args).apply_to_plan(plan, ids, now_s)

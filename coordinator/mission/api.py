"""The async Python API for mission scripts: steps to a running swarm over Zenoh.

A script talks to a swarm by name, from any machine that reaches its Zenoh network::

    import asyncio
    from coordinator.mission import steps as s
    from coordinator.mission.api import Swarm

    async def main() -> None:
        async with await Swarm.connect("paper-triangle") as swarm:
            await swarm.run([s.Form("triangle", 1.0), s.Hold(10.0), s.MoveTo((2.0, 0.0), 20.0),
                             s.WaitUntil("centroid_within", 0.05, 15.0, "hold"), s.Land()])
            async for m in swarm.metrics(limit=5):
                print(m.centroid_err_m)

    asyncio.run(main())

Each step is a ``CommandMsg`` on ``formup/<swarm>/mission/command``; the coordinator (the process
hosting the leader) answers on ``mission/event`` with ``accepted`` / ``rejected``, then
``running`` and ``done`` / ``failed`` (see :mod:`coordinator.runtime.executor` for the queueing
rules). :meth:`Swarm.send` awaits the end of one step and raises a typed error:
:class:`StepRejected` (invalid for this swarm), :class:`StepFailedError` (it ran and failed, e.g.
a wait step's timeout) or :class:`StepTimeout` (no answer in time: no coordinator, or it is lost).

Waiting is visible and bounded: :meth:`Swarm.connect` waits (``timeout_s``, default 10 s) for
the swarm's coordinator (its liveliness token ``formup/<swarm>/alive/coordinator``), tells
``on_wait`` within its first second what it waits for (``waiting for swarm 'S' on ENDPOINTS: no
coordinator yet ...``), and raises :class:`~coordinator.errors.SwarmUnreachable` (exit status 5
in the CLI) when nothing answered.
"""

from __future__ import annotations

import asyncio
import itertools
import os
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coordinator.bus.codec import CommandMsg, EventMsg, MetricsMsg, VehicleStateMsg
from coordinator.bus.session import Bus, open_bus
from coordinator.errors import EXIT_MISSION, EXIT_SWARM, FormupError, SwarmUnreachable
from coordinator.mission import steps as steps_mod

#: seconds added to a step's own duration before :class:`StepTimeout`
MARGIN_S = 30.0
#: how long a flight step (arm, takeoff, land, disarm) may take
FLIGHT_STEP_S = 90.0
#: the liveliness id the coordinator declares (coordinator.runtime.supervisor)
COORDINATOR_ID = "coordinator"
#: how long :meth:`Swarm.connect` waits for the coordinator by default (s)
CONNECT_TIMEOUT_S = 10.0
#: the first progress line comes after this long without the coordinator (s), then every
#: WAIT_REPEAT_S
FIRST_WAIT_LINE_S = 0.3
WAIT_REPEAT_S = 5.0


class StepRejected(FormupError):
    """The coordinator refused the step (``detail`` names the field and the reason)."""

    exit_code = EXIT_MISSION

    def __init__(self, command: str, detail: str) -> None:
        self.command, self.detail = command, detail
        super().__init__(f"{command} rejected: {detail}")


class StepFailedError(FormupError):
    """The step ran and failed (``detail`` says why)."""

    exit_code = EXIT_MISSION

    def __init__(self, command: str, detail: str) -> None:
        self.command, self.detail = command, detail
        super().__init__(f"{command} failed: {detail}")


class StepTimeout(FormupError):
    """No answer in ``waited_s``: no coordinator on this swarm, or it stopped answering."""

    exit_code = EXIT_SWARM

    def __init__(self, command: str, waited_s: float, last_state: str) -> None:
        self.command, self.waited_s, self.last_state = command, waited_s, last_state
        super().__init__(
            f"{command}: no {'answer' if not last_state else 'end'} within {waited_s:.0f} s"
            + (f" (last: {last_state})" if last_state else "")
        )


@dataclass(frozen=True)
class StepResult:
    """How one step ended: its id, the events seen (state, detail) and its wall duration (s)."""

    command: str
    command_id: str
    events: tuple[tuple[str, str], ...]
    duration_s: float


def describe_endpoints(
    zenoh_config: str | Path, mode: str | None, listen: list[str] | None,
    connect: list[str] | None,
) -> str:  # fmt: skip
    """The endpoints a session of this configuration reaches, for messages: those it connects
    to, else those it listens on (``tcp/127.0.0.1:7446``, comma separated)."""
    import json

    from coordinator.bus.zconfig import load_config

    try:
        cfg = load_config(str(zenoh_config), mode=mode, listen=listen, connect=connect)
        found: list[str] = []
        for key in ("connect/endpoints", "listen/endpoints"):
            value = json.loads(cfg.get_json(key))
            if isinstance(value, dict):  # per-mode endpoints
                value = value.get(json.loads(cfg.get_json("mode")), [])
            found = [str(e) for e in value]
            if found:
                break
    except (FormupError, ValueError, KeyError):
        found = []
    return ", ".join(found) or f"the endpoints of {zenoh_config}"


def step_timeout_s(step: Any) -> float:
    """How long to wait for ``step`` before :class:`StepTimeout` (s)."""
    command = steps_mod.to_command(step)[0]
    if command in steps_mod.FLIGHT_COMMANDS:
        return FLIGHT_STEP_S
    if isinstance(step, steps_mod.WaitUntil):
        return float(step.timeout_s) + MARGIN_S
    return (step.duration() or 0.0) + MARGIN_S


class Swarm:
    """A connection to one swarm's mission interface (open with :meth:`connect`)."""

    def __init__(self, bus: Bus, name: str) -> None:
        self.bus = bus
        self.name = name
        self._ids = itertools.count(1)
        self._prefix = f"api{os.getpid()}-{id(self) & 0xFFFF:x}"
        self._waiters: dict[str, asyncio.Queue[EventMsg]] = {}
        self._event_listeners: list[Callable[[EventMsg], None]] = []
        #: the Zenoh endpoints this session uses, for messages ("tcp/127.0.0.1:7446")
        self.endpoints = "its Zenoh endpoints"
        bus.subscribe_events(self._on_event)

    @classmethod
    async def connect(
        cls,
        name: str,
        zenoh_config: str | Path | None = None,
        *,
        mode: str | None = None,
        listen: list[str] | None = None,
        connect: list[str] | None = None,
        timeout_s: float | None = CONNECT_TIMEOUT_S,
        on_wait: Callable[[str], None] | None = None,
    ) -> Swarm:
        """Open a Zenoh session (default: the packaged loopback configuration) for ``name`` and
        wait up to ``timeout_s`` for its coordinator (None: do not wait); progress lines go to
        ``on_wait``. :class:`~coordinator.errors.SwarmUnreachable` if it does not answer."""
        if zenoh_config is None:
            from importlib import resources

            zenoh_config = str(resources.files("coordinator.data").joinpath("loopback.json5"))
        bus = open_bus(zenoh_config, name, mode=mode, listen=listen, connect=connect,
                       loop=asyncio.get_running_loop())  # fmt: skip
        swarm = cls(bus, name)
        swarm.endpoints = describe_endpoints(zenoh_config, mode, listen, connect)
        if timeout_s is not None:
            try:
                await swarm.wait_coordinator(timeout_s, on_wait)
            except BaseException:
                await swarm.close()
                raise
        return swarm

    async def wait_coordinator(
        self, timeout_s: float = CONNECT_TIMEOUT_S, on_wait: Callable[[str], None] | None = None
    ) -> None:
        """Wait for the coordinator's liveliness token; say what is missing to ``on_wait``
        after :data:`FIRST_WAIT_LINE_S` and every :data:`WAIT_REPEAT_S`; raise
        :class:`~coordinator.errors.SwarmUnreachable` after ``timeout_s``."""
        watch = self.bus.watch_alive()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        next_line = t0 + FIRST_WAIT_LINE_S
        try:
            while COORDINATOR_ID not in watch.alive:
                now = loop.time()
                if now - t0 > timeout_s:
                    raise SwarmUnreachable(self.name, self.endpoints, "coordinator", timeout_s)
                if on_wait is not None and now >= next_line:
                    agents = sorted(a for a in watch.alive if not a.startswith("claim-"))
                    seen = f" (agents alive: {', '.join(agents)})" if agents else ""
                    on_wait(f"waiting for swarm {self.name!r} on {self.endpoints}: no "
                            f"coordinator yet{seen}; giving up after {timeout_s:g} s")  # fmt: skip
                    next_line = now + WAIT_REPEAT_S
                await asyncio.sleep(0.02)
        finally:
            watch.close()
        await asyncio.sleep(0.05)  # the session's routes to the coordinator's subscriber

    async def wait_reachable(self, timeout_s: float = 3.0) -> bool:
        """:meth:`wait_coordinator` as a boolean (False after ``timeout_s``)."""
        try:
            await self.wait_coordinator(timeout_s)
        except SwarmUnreachable:
            return False
        return True

    async def __aenter__(self) -> Swarm:
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        self.bus.close()

    def _on_event(self, ev: EventMsg) -> None:
        q = self._waiters.get(ev.command_id)
        if q is not None:
            q.put_nowait(ev)
        for fn in self._event_listeners:
            fn(ev)

    # -- steps -------------------------------------------------------------------------------

    async def send(
        self,
        step: Any,
        *,
        timeout_s: float | None = None,
        on_event: Callable[[EventMsg], None] | None = None,
    ) -> StepResult:
        """Send one step and wait for its end; typed errors as in the module docstring."""
        command, args = steps_mod.to_command(step)
        return await self.send_command(command, args, timeout_s=timeout_s or step_timeout_s(step),
                                       on_event=on_event)  # fmt: skip

    async def send_command(
        self,
        command: str,
        args: Mapping[str, Any],
        *,
        timeout_s: float = FLIGHT_STEP_S,
        on_event: Callable[[EventMsg], None] | None = None,
    ) -> StepResult:
        """:meth:`send` for a raw ``(command, args)``, as ``formup cmd`` and the dashboard send."""
        loop = asyncio.get_running_loop()
        command_id = f"{self._prefix}-{next(self._ids)}"
        queue: asyncio.Queue[EventMsg] = asyncio.Queue()
        self._waiters[command_id] = queue
        t0 = loop.time()
        seen: list[tuple[str, str]] = []
        try:
            self.bus.publish_command(CommandMsg(command, command_id, dict(args), self._prefix))
            while True:
                left = timeout_s - (loop.time() - t0)
                try:
                    ev = await asyncio.wait_for(queue.get(), max(left, 0.0))
                except TimeoutError:
                    raise StepTimeout(command, timeout_s, seen[-1][0] if seen else "") from None
                seen.append((ev.state, ev.detail))
                if on_event is not None:
                    on_event(ev)
                if ev.state == "rejected":
                    raise StepRejected(command, ev.detail)
                if ev.state == "failed":
                    raise StepFailedError(command, ev.detail)
                if ev.state == "done":
                    return StepResult(command, command_id, tuple(seen), loop.time() - t0)
        finally:
            self._waiters.pop(command_id, None)

    async def run(
        self, steps: Iterable[Any], on_event: Callable[[Any, EventMsg], None] | None = None
    ) -> list[StepResult]:
        """Send ``steps`` one after the other, each once the previous is done; the first
        rejection or failure raises (the swarm then does what the failed step's policy says)."""
        results = []
        for step in steps:
            cb = None if on_event is None else (lambda ev, step=step: on_event(step, ev))
            results.append(await self.send(step, on_event=cb))
        return results

    # -- streams -----------------------------------------------------------------------------

    async def _stream(self, subscribe: Callable[[Callable[[Any], None]], Any],
                      limit: int | None) -> AsyncIterator[Any]:  # fmt: skip
        queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=1000)

        def put(m: Any) -> None:
            if queue.full():  # a slow reader sees the newest messages
                queue.get_nowait()
            queue.put_nowait(m)

        sub = subscribe(put)
        try:
            for _ in itertools.count() if limit is None else range(limit):
                yield await queue.get()
        finally:
            sub.close()

    def states(self, limit: int | None = None) -> AsyncIterator[VehicleStateMsg]:
        """Every vehicle's published state, as it arrives."""
        return self._stream(self.bus.subscribe_states, limit)

    def metrics(self, limit: int | None = None) -> AsyncIterator[MetricsMsg]:
        """The swarm's metrics (10 Hz from the coordinator)."""
        return self._stream(self.bus.subscribe_metrics, limit)

    def events(self, limit: int | None = None) -> AsyncIterator[EventMsg]:
        """Every step event and unsolicited event (lost vehicles, mission clock)."""
        return self._stream(self.bus.subscribe_events, limit)

"""Whether a vehicle may arm: what the readiness messages said (:class:`ReadyFacts`), what is
still missing, and the bounded wait for it (:class:`Readiness`, which
:class:`~coordinator.link.autopilot.Autopilot` inherits; the profiles refine it).

Readiness
---------
:meth:`Autopilot.wait_ready` waits, before anything arms, for the autopilot's own readiness
(``../shared/AUTOPILOTS.md``), bounded by a timeout, reporting what it still waits for:

- both: ATTITUDE and LOCAL_POSITION_NED arriving, the HEARTBEAT out of BOOT/CALIBRATING, and the
  pre-arm bit (SYS_STATUS ``onboard_control_sensors_health`` 0x10000000) when the autopilot
  runs arming checks (PX4: always; it sets the bit in ``health`` only, not in ``present``, ~5 s
  after boot in SITL, with "Preflight Fail: ..." texts before; ArduPilot: unless
  ``ARMING_CHECK`` is 0, when the bit never comes on; another autopilot: when it reports the
  bit present);
- ArduPilot also: its EKF origin (GPS_GLOBAL_ORIGIN; LOCAL_POSITION_NED appears only once the
  origin is set and the EKF uses GPS: origin 20 s, position 42 s after boot, measured on
  ``../shared/ardupilot-sitl``), a healthy EKF (SYS_STATUS AHRS bit, when present) and a GPS 3D
  fix (GPS_RAW_INT). GPS_RAW_INT and GPS_GLOBAL_ORIGIN are requested at 2 Hz; an autopilot that
  refuses one (vehiclesim) has that fact left unchecked, and says so. (EKF_STATUS_REPORT would
  say more, but it is in ArduPilot's dialect, which the codec does not decode.)

Every :data:`READY_REPEAT_S` the streams behind what is still missing are asked for again (a
request can be lost, or ignored by an autopilot still booting). A vehicle not ready in time
raises :class:`NotReady` naming what is missing (and the last ``PreArm:`` / ``Preflight Fail:``
text).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink

from coordinator.errors import EXIT_VEHICLE, FormupError
from coordinator.link.flight import FlightConfig
from coordinator.link.linkerrors import CommandRejected, LinkTimeout
from coordinator.link.vehicle import VehicleLink
from mavcodec.messages import MAVLinkMessage

log = logging.getLogger(__name__)


class NotReady(FormupError):
    """``vehicle`` did not become ready within ``waited_s``; ``missing`` says what it lacked."""

    exit_code = EXIT_VEHICLE

    def __init__(self, vehicle: str, waited_s: float, missing: list[str]) -> None:
        self.vehicle, self.waited_s, self.missing = vehicle, waited_s, list(missing)
        super().__init__(
            f"{vehicle}: not ready within {waited_s:.0f} s: no {'; no '.join(missing)}"
        )


SYS_STATUS_PREARM_CHECK = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
MAV_STATE_BOOT, MAV_STATE_CALIBRATING = 1, 2
SYS_STATUS_AHRS = 0x200000  # MAV_SYS_STATUS_AHRS: ArduPilot's EKF health
READY_STREAM_HZ = 2.0
#: how often :meth:`Autopilot.wait_ready` repeats an unchanged progress line (s)
READY_REPEAT_S = 5.0
#: a vehicle ready within this long (s) prints no progress line (its first SYS_STATUS may take
#: a few hundred ms: a fleet of vehiclesim or PX4 vehicles starts silently)
READY_QUIET_S = 0.5


@dataclass
class ReadyFacts:
    """What the readiness messages said last (None: not received yet; ``unchecked``: the
    streams the autopilot refused)."""

    sys_present: int | None = None
    sys_health: int | None = None
    gps_fix: int | None = None
    origin_set: bool = False
    prearm_text: str = ""
    unchecked: set[str] = field(default_factory=set)

    def observe(self, m: MAVLinkMessage) -> None:
        t = m.get_type()
        if t == "SYS_STATUS":
            self.sys_present = int(m.onboard_control_sensors_present)
            self.sys_health = int(m.onboard_control_sensors_health)
        elif t == "GPS_RAW_INT":
            self.gps_fix = int(m.fix_type)
        elif t == "GPS_GLOBAL_ORIGIN":
            self.origin_set = True
        elif t == "STATUSTEXT":
            text = m.text.decode(errors="replace") if isinstance(m.text, bytes) else str(m.text)
            if text.startswith(("PreArm:", "Preflight Fail:")):  # ArduPilot, PX4
                self.prearm_text = text.rstrip("\x00").strip()


class Readiness:
    """The readiness checks and wait of an :class:`~coordinator.link.autopilot.Autopilot`
    (see the module docstring); a profile overrides the ``_``-methods for its autopilot."""

    link: VehicleLink
    config: FlightConfig
    ready_facts: ReadyFacts

    #: readiness streams this profile requests (message id, what it tells), at READY_STREAM_HZ
    ready_streams: ClassVar[tuple[tuple[int, str], ...]] = ()

    def _requires_prearm(self) -> bool:
        """Whether the pre-arm bit must be on (PX4: whenever SYS_STATUS reports it present)."""
        f = self.ready_facts
        return f.sys_present is not None and bool(f.sys_present & SYS_STATUS_PREARM_CHECK)

    def missing(self) -> list[str]:
        """What the vehicle still lacks before it may arm ([] = ready), in words."""
        s, f = self.link.state, self.ready_facts
        out: list[str] = []
        if s.system_status in (MAV_STATE_BOOT, MAV_STATE_CALIBRATING):
            out.append("end of boot (HEARTBEAT system_status BOOT/CALIBRATING)")
        if not s.has_attitude:
            out.append("ATTITUDE")
        if not s.has_position:
            out.append(self._position_missing())
        out += self._estimator_missing()
        if (
            s.has_position and not self.link.origin_known
        ):  # positions enter the law in the swarm frame
            out.append(f"its origin in the swarm frame ({self.link.origin_status})")
        if self._requires_prearm() and not (f.sys_health or 0) & SYS_STATUS_PREARM_CHECK:
            why = f" (last: {f.prearm_text!r})" if f.prearm_text else ""
            out.append(f"pre-arm checks passed (SYS_STATUS pre-arm bit){why}")
        return out

    def _position_missing(self) -> str:
        return "LOCAL_POSITION_NED (position estimate)"

    def _estimator_missing(self) -> list[str]:
        return []

    async def _start_ready_streams(self, say: Any) -> None:
        for msg_id, what in self.ready_streams:
            try:
                await self.link.set_message_interval(msg_id, READY_STREAM_HZ)
            except (CommandRejected, LinkTimeout) as exc:
                self.ready_facts.unchecked.add(what)
                say(f"{self.link.name}: {what} not checked (stream {msg_id} refused: {exc})")

    async def _ask_again(self) -> None:
        """Ask again for the streams behind what is still missing (a request may be lost, or
        ignored by an autopilot still booting); a refusal or silence is left to the timeout."""
        s, f = self.link.state, self.ready_facts
        wants = []
        if not s.has_attitude:
            wants.append((mavlink.MAVLINK_MSG_ID_ATTITUDE, self.config.stream_rate_hz))
        if not s.has_position:
            wants.append((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.config.stream_rate_hz))
        if f.sys_health is None or not f.sys_health & SYS_STATUS_PREARM_CHECK:
            wants.append((mavlink.MAVLINK_MSG_ID_SYS_STATUS, READY_STREAM_HZ))
        for msg_id, rate in wants:
            with contextlib.suppress(CommandRejected, LinkTimeout):
                await self.link.set_message_interval(msg_id, rate)

    async def wait_ready(self, timeout_s: float, say: Any = None, poll_s: float = 0.1) -> None:
        """Wait until :meth:`missing` is empty; :class:`NotReady` after ``timeout_s``.

        ``say(line)`` gets one progress line once something has been missing for
        :data:`READY_QUIET_S`, again when what is missing changes, and every
        :data:`READY_REPEAT_S` seconds: ``vehicle 1: waiting for
        ... (12 s of 90 s)``; then ``vehicle 1: ready`` after a wait."""
        say = say or (lambda line: log.info("%s", line))
        link = self.link
        link.listeners.append(self.ready_facts.observe)
        try:
            await self._start_ready_streams(say)
            t0 = link.clock()
            shown, t_shown, t_asked = None, -math.inf, t0
            while True:
                now = link.clock()
                missing = self.missing()
                if not missing:
                    if shown is not None:
                        say(f"{link.name}: ready after {now - t0:.0f} s")
                    return
                if now - t0 > timeout_s:
                    raise NotReady(link.name, now - t0, missing)
                if now - t_asked >= READY_REPEAT_S:
                    t_asked = now
                    await self._ask_again()
                quiet = now - t0 < READY_QUIET_S  # ready at once (the usual case): no lines
                if not quiet and (missing != shown or now - t_shown >= READY_REPEAT_S):
                    say(f"{link.name}: waiting for {'; '.join(missing)} "
                        f"({now - t0:.0f} s of {timeout_s:.0f} s)")  # fmt: skip
                    shown, t_shown = missing, now
                await asyncio.sleep(poll_s)
        finally:
            with contextlib.suppress(ValueError):
                link.listeners.remove(self.ready_facts.observe)

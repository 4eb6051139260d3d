"""MAVLink 2 over UDP for one simulated vehicle.

One non-blocking UDP socket per vehicle, drained once per physics tick (:meth:`Endpoint.poll`).
Each datagram is parsed on its own with pymavlink's ``MAVLink.parse_buffer`` in robust mode (a
frame never spans datagrams on UDP): bad CRCs, bad prefixes and truncated frames become counted
``BAD_DATA``; unknown message ids, messages for other system ids, non-finite values and
unnormalised quaternions are counted in :attr:`Endpoint.counters` and dropped (or, where the
autopilot accepts them, applied and counted). Incoming messages go through a table from message
type to handler and ``COMMAND_LONG``/``COMMAND_INT`` through a table from command id to handler;
the handlers are :class:`vehiclesim.handlers.Handlers`. MAVLink 2 signing as PX4 (optional).

Outgoing frames of one tick are bundled into datagrams of at most :data:`MAX_DATAGRAM` bytes
(several MAVLink frames per datagram, as PX4 sends them); every frame carries the vehicle's next
sequence number (shared with the fleet's batch telemetry encoder). The remote is the configured
address until the first datagram arrives, then the source of that datagram (PX4's behaviour);
with no configured remote (listen-only) nothing is sent before someone talks to the vehicle.
"""

from __future__ import annotations

import collections
import socket
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavcodec.messages import FIXED, decode_frame
from mavcodec.signing import OK, RESULT_NAMES, Signing
from vehiclesim import autopilot as apl
from vehiclesim.handlers import Handlers
from vehiclesim.schedule import Schedule
from vehiclesim.signing import UNSIGNED_OK, SigningSocket
from vehiclesim.snapshot import Snapshot, VehicleStatus

MAX_DATAGRAM = 1400
MAX_DATAGRAMS_PER_POLL = 256  # more than this in one tick is a flood: read and drop the rest
MAX_DRAIN_PER_POLL = 4096

#: decoded from their fixed layout when a datagram is exactly one frame of them
_FAST_RX = {
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: FIXED[mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET]
}


class Endpoint(Handlers):
    """The MAVLink side of one vehicle.

    ``snapshot`` returns the fleet's current :class:`~vehiclesim.snapshot.Snapshot`;
    ``schedule`` is the fleet's shared :class:`~vehiclesim.schedule.Schedule` (row ``index``).
    """

    def __init__(
        self,
        index: int,
        ap: apl.Autopilot,
        sock: socket.socket,
        remote: tuple[str, int] | None,
        schedule: Schedule,
        snapshot: Callable[[], Snapshot],
        status: VehicleStatus,
        compid: int = 1,
        seq: np.ndarray | None = None,
        remote_known: np.ndarray | None = None,
        pending: set[int] | None = None,
    ) -> None:
        self.index = index
        self.ap = ap
        self.sysid = ap.sysid
        self.compid = compid
        self.sock = sock
        # shared with the fleet's batch encoder: the next sequence number (row ``index``) and
        # whether a remote is known (kept up to date by the ``remote`` setter)
        self._seq = np.zeros(index + 1, dtype=np.int64) if seq is None else seq
        self._remote_known = (
            np.zeros(index + 1, dtype=bool) if remote_known is None else remote_known
        )
        self._remote: tuple[str, int] | None = None
        self.remote = remote
        self.locked_remote = False
        self.schedule = schedule
        self.snapshot = snapshot
        self.status = status
        self.tx = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.counters: collections.Counter[str] = collections.Counter()
        self.out: list[bytes] = []
        # shared with the fleet: indices of endpoints that may have queued frames in ``out``
        self._pending: set[int] = set() if pending is None else pending
        self.now_s = 0.0
        self.sent_datagrams = 0
        self.sent_frames = 0
        self.param_names = sorted(ap.params)
        self.handlers = self._message_handlers()
        self.commands = self._command_handlers()
        self._unknown_logged: set[str] = set()
        #: MAVLink 2 signing as PX4 (vehiclesim/signing.py); None: off
        self.signing: Signing | None = None
        self.handlers["SETUP_SIGNING"] = self._on_setup_signing

    # ------------------------------------------------------------------ signing
    def enable_signing(self, key: bytes, link_id: int = 0, initial_timestamp: int = 0) -> None:
        """Sign every frame sent and accept only signed frames (PX4's MAV_SIGN_CFG = 2);
        an all-zero key with timestamp 0 turns signing off, as SETUP_SIGNING does on PX4."""
        raw = self.sock.raw if isinstance(self.sock, SigningSocket) else self.sock
        if not any(key) and initial_timestamp == 0:
            self.signing = None
            self.sock = raw
            return
        self.signing = Signing(key, link_id, initial_timestamp=initial_timestamp)
        self.sock = SigningSocket(raw, self.signing)  # type: ignore[assignment]

    def _on_setup_signing(self, msg: Any) -> None:
        # reached only by an accepted frame: unsigned when signing is off, else signed and valid.
        # PX4 (upstream 2026, ../shared/px4-sitl) refuses it while armed ("MAVLink signing:
        # rejected while armed") and a blank key that is not signed (which is a no-op here)
        if msg.target_system not in (0, self.sysid):
            return
        if self.ap.armed:
            self.counters["setup_signing_rejected"] += 1
            return
        self.enable_signing(bytes(msg.secret_key), 0, msg.initial_timestamp)
        self.counters["setup_signing"] += 1

    def _verified(self, msgs: list[Any]) -> list[Any]:
        """With signing on: the signed, valid messages (and PX4's unsigned exceptions)."""
        sig = self.signing
        if sig is None:
            return msgs
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                out.append(m)
                continue
            if not m.get_header().incompat_flags & 1:
                if m.get_msgId() in UNSIGNED_OK:
                    out.append(m)
                else:
                    self.counters["unsigned_rejected"] += 1
                continue
            verdict = sig.check(m.get_msgbuf())
            if verdict == OK:
                out.append(m)
            else:
                self.counters[RESULT_NAMES[verdict]] += 1
        return out

    # ------------------------------------------------------------------ I/O
    @property
    def remote(self) -> tuple[str, int] | None:
        """Where telemetry goes (None: nobody yet)."""
        return self._remote

    @remote.setter
    def remote(self, addr: tuple[str, int] | None) -> None:
        self._remote = addr
        self._remote_known[self.index] = addr is not None

    @property
    def seq(self) -> int:
        """The sequence number of the next frame (0..255)."""
        return int(self._seq[self.index])

    @property
    def dropped(self) -> int:
        """Total count of dropped or corrected inputs."""
        c = self.counters
        return sum(c.values()) if c else 0

    def poll(self, now_s: float) -> int:
        """Read every waiting datagram and handle it; returns how many were read."""
        self.now_s = now_s
        n = 0
        while n < MAX_DRAIN_PER_POLL:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters["recv_error"] += 1
                break
            n += 1
            if n > MAX_DATAGRAMS_PER_POLL:
                self.counters["flood_dropped"] += 1
                continue
            self.handle_datagram(data, addr)
        return n

    def handle_datagram(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        """Parse one datagram and dispatch its messages (never raises)."""
        if addr is not None and not self.locked_remote:
            self.remote = addr
            self.locked_remote = True
        sig = self.signing
        fast = decode_frame(data, sig is not None, _FAST_RX)  # the 50 Hz setpoint: no pymavlink
        if fast is not None:
            if sig is not None and (verdict := sig.check(data)) != OK:
                self.counters[RESULT_NAMES[verdict]] += 1
                return
            self.handle_message(fast)
            return
        rx = self.rx
        rx.buf = bytearray()
        rx.buf_index = 0
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed frames even when robust
            self.counters["parse_error"] += 1
            return
        if rx.buf_len() > 0:
            self.counters["truncated"] += 1
        for msg in self._verified(msgs):
            self.handle_message(msg)

    def handle_message(self, msg: Any) -> None:
        """Dispatch one parsed message (never raises)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            self.counters["bad_crc" if "CRC" in reason else "bad_data"] += 1
            return
        if mtype.startswith("UNKNOWN_"):
            self.counters["unknown_id"] += 1
            return
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            self.counters["other_system"] += 1
            return
        tcomp = getattr(msg, "target_component", None)
        if (
            tcomp is not None
            and tcomp not in (0, self.compid)
            and mtype != "SET_POSITION_TARGET_LOCAL_NED"
        ):
            self.counters["other_component"] += 1
            return
        handler = self.handlers.get(mtype)
        if handler is None:
            self.counters["unhandled"] += 1
            self._unknown_logged.add(mtype)
            return
        try:
            handler(msg)
        except Exception:  # a handler bug must not stop the vehicle
            self.counters["handler_error"] += 1

    def pack(self, msg: Any) -> bytes:
        """Pack ``msg`` with the next sequence number (and advance it)."""
        tx = self.tx
        tx.seq = int(self._seq[self.index])
        frame = msg.pack(tx)
        self._seq[self.index] = (tx.seq + 1) & 0xFF
        return frame

    def send(self, msg: Any) -> None:
        """Queue one message for this tick's datagram(s) (sequence numbers in queue order)."""
        self.out.append(self.pack(msg))
        self._pending.add(self.index)

    def send_bytes(self, frame: bytes) -> None:
        """Queue one already packed frame."""
        self.out.append(frame)
        self._pending.add(self.index)

    def send_block(self, block: bytes | memoryview, frames: int) -> None:
        """Send ``frames`` already packed, concatenated frames (< :data:`MAX_DATAGRAM` bytes)
        after the queued ones: one datagram when nothing is queued."""
        if self.out:
            self.flush(block, frames)
            return
        try:
            self.sock.sendto(block, self._remote)  # type: ignore[arg-type]
            self.sent_datagrams += 1
            self.sent_frames += frames
        except OSError:
            self.counters["send_error"] += 1

    def flush(self, block: bytes | memoryview = b"", block_frames: int = 0) -> None:
        """Send the queued frames (then ``block``, ``block_frames`` concatenated frames),
        several per datagram."""
        if not self.out and not block_frames:
            return
        frames, self.out = self.out, []
        if self.remote is None:
            return
        if block_frames:
            frames.append(bytes(block))
        buf = b""
        for f in frames:
            if buf and len(buf) + len(f) > MAX_DATAGRAM:
                self._sendto(buf)
                buf = b""
            buf += f
        if buf:
            self._sendto(buf)
        self.sent_frames += len(frames) + max(block_frames - 1, 0)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.remote)  # type: ignore[arg-type]
            self.sent_datagrams += 1
        except OSError:
            self.counters["send_error"] += 1

    def drain_events(self) -> None:
        """Send the autopilot's queued STATUSTEXTs."""
        if self.ap.events:
            for severity, text in self.ap.events:
                self.send(self.tx.statustext_encode(severity, text.encode()[:50]))
            self.ap.events.clear()

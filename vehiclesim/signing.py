"""MAVLink 2 signing on the vehicle's side, as PX4 does it (``MavlinkSignControl``).

The frame format, the signature and the acceptance rules (streams, timestamps) are
:class:`mavcodec.signing.Signing`'s, which the coordinator's links use too. Here: PX4's policy
with a key set (MAV_SIGN_CFG = 2, "always"): RADIO_STATUS, ADSB_VEHICLE and COLLISION are still
accepted unsigned, everything else unsigned is dropped; and the socket that signs every frame
the vehicle sends. SETUP_SIGNING sets the key and the initial timestamp; an all-zero key with
timestamp 0 turns signing off (the endpoint).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from mavcodec.signing import Signing

UNSIGNED_OK = frozenset(
    (mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
     mavlink.MAVLINK_MSG_ID_COLLISION)
)  # fmt: skip


class SigningSocket:
    """A UDP socket whose ``sendto`` signs every frame of the datagram (what the fleet and the
    endpoint send goes through ``Endpoint.sock``); everything else is the socket's."""

    def __init__(self, sock: object, signing: Signing) -> None:
        self.raw = sock
        self.signing = signing

    def sendto(self, data: bytes | bytearray | memoryview, addr: object) -> int:
        return self.raw.sendto(self.signing.sign_frames(data), addr)  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self.raw, name)

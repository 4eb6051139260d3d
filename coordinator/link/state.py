"""What a reader of a vehicle's state may rely on: the :class:`VehicleStateView` Protocol.

A link's ``state`` (:class:`coordinator.link.translate.VehicleState`, built from the vehicle's
MAVLink stream) is one. The runtime's agents read their vehicle through it (a
``Callable[[], VehicleStateView]``), so the law's inputs are typed without naming the link's
dataclass, and a test or a benchmark may hand them any object with these read-only fields.

Frames and units are :mod:`coordinator.link.translate`'s: ``pos_ned_m`` (m) and
``vel_ned_mps`` (m/s) NED in the swarm frame; ``euler_rad`` ZYX (roll, pitch, yaw) of the FRD
body in NED; ``t_position_s``/``t_attitude_s`` the receive (or vehicle) times of the newest
LOCAL_POSITION_NED and attitude, NaN before the first; ``has_position``/``has_attitude``: they
are not NaN; ``armed``: HEARTBEAT base_mode bit 128.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

Vec3 = tuple[float, float, float]


class VehicleStateView(Protocol):
    """The fields of one vehicle's state that the runtime reads (module docstring)."""

    @property
    def pos_ned_m(self) -> Vec3: ...

    @property
    def vel_ned_mps(self) -> Vec3: ...

    @property
    def euler_rad(self) -> Vec3: ...

    @property
    def t_position_s(self) -> float: ...

    @property
    def t_attitude_s(self) -> float: ...

    @property
    def has_position(self) -> bool: ...

    @property
    def has_attitude(self) -> bool: ...

    @property
    def armed(self) -> bool: ...


if TYPE_CHECKING:  # the link's state is one (checked by mypy, nothing imported at run time)
    from coordinator.link.translate import VehicleState

    _LINK_STATE: type[VehicleStateView] = VehicleState

"""A flying vehicle's own sensor faults, from what its autopilot says (SYS_STATUS).

The law trusts each vehicle's estimate. An autopilot whose estimate loses a sensor while it flies
goes on reporting a position, dead-reckoned on its IMU, that drifts away by metres within
seconds, and the law (and, through consensus, every other vehicle) follows it. PX4 SIH did that in
4 of 833 vehicle flights recorded on ../shared/px4-sitl (docs/sitl-figures.md, "A vehicle's own
fault"): its simulated compass, barometer, GPS and battery stopped just after arming (SYS_STATUS
said so 0.5-3.6 s after), PX4 stayed in OFFBOARD ("Switching to Hold is currently not
available") and one vehicle flew off by 12 m while formup flew the others after it.

What is watched: the estimate's sensors, :data:`ESTIMATE_SENSORS` (MAV_SYS_STATUS_SENSOR bits:
gyro, accelerometer, compass, barometer, GPS, and the AHRS bit, ArduPilot's EKF health). A bit is
a fault when the autopilot reports it enabled (``onboard_control_sensors_enabled``) and not
healthy (``_health``) for :data:`PERSIST_S` in the air (armed) after it was seen healthy once,
on the ground or in the air, since the vehicle connected: a sensor that never was healthy is what
the vehicle flies with (its readiness checks passed), not a new fault; one SYS_STATUS with a bit
off (a blip) is not either; a sensor that failed in one flight and stays failed is a fault again
1 s into the next. Measured: across the 1169
vehicle logs of the recorded SITL and vehiclesim flights (833 PX4 or vehiclesim, 273 ArduCopter),
no bit of :data:`ESTIMATE_SENSORS` went unhealthy in flight except in the 4 PX4 SIH faults, where
compass and barometer went at once (in the CI flight 3.2 s after PX4's "MAG #0 failed: TIMEOUT!").

Pure: :class:`SensorWatch` is fed (enabled, health, time) and answers with the faulty bits;
:func:`sensor_names` names them.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

#: MAV_SYS_STATUS_SENSOR bits of the estimate, and their names in a fault's line
ESTIMATE_SENSORS: dict[int, str] = {
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO: "gyro",
    mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "accelerometer",
    mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG: "compass",
    mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE: "barometer",
    mavlink.MAV_SYS_STATUS_SENSOR_GPS: "GPS",
    mavlink.MAV_SYS_STATUS_AHRS: "AHRS",
}
ESTIMATE_MASK = sum(ESTIMATE_SENSORS)
#: a bit must stay unhealthy this long (s) to be a fault: two SYS_STATUS at the 2 Hz formup asks
PERSIST_S = 1.0


def sensor_names(bits: int) -> list[str]:
    """The names of the :data:`ESTIMATE_SENSORS` in ``bits``, in bit order."""
    return [name for bit, name in ESTIMATE_SENSORS.items() if bits & bit]


class SensorWatch:
    """One vehicle's estimate sensors (see the module docstring); :meth:`update` with each
    SYS_STATUS fact, armed or not."""

    def __init__(self, persist_s: float = PERSIST_S) -> None:
        self.persist_s = persist_s
        #: bits seen healthy since the watch began
        self.seen_healthy = 0
        #: bit -> the time it was first seen unhealthy (after healthy), while it stays so
        self.since_s: dict[int, float] = {}

    def update(self, enabled: int, health: int, now_s: float, armed: bool = True) -> int:
        """Feed one SYS_STATUS (``enabled``, ``health``; negative = not received yet) seen at
        ``now_s``; returns the faulty bits (0: none): those unhealthy in the air for at least
        ``persist_s`` (on the ground, ``armed`` False, it only learns what is healthy)."""
        if enabled < 0 or health < 0:
            return 0
        watched = enabled & ESTIMATE_MASK
        self.seen_healthy |= watched & health
        bad = watched & ~health & self.seen_healthy if armed else 0
        for bit in list(self.since_s):
            if not bad & bit:
                del self.since_s[bit]
        faulty = 0
        for bit in ESTIMATE_SENSORS:
            if bad & bit:
                t0 = self.since_s.setdefault(bit, now_s)
                if now_s - t0 >= self.persist_s:
                    faulty |= bit
        return faulty

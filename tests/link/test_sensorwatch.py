"""coordinator.link.sensorwatch: a flying vehicle's own sensor fault, from SYS_STATUS.

Held to PX4 SIH's real fault (tests/data/px4_sih_sensor_fault.npz: vehicle 2's compass and
barometer went unhealthy 3.2 s after "MAG #0 failed: TIMEOUT!" and stayed so) and to the rules of
the module docstring: a blip shorter than PERSIST_S, a sensor never healthy and one not enabled
are not faults.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coordinator.link.sensorwatch import ESTIMATE_MASK, PERSIST_S, SensorWatch, sensor_names

DATA = Path(__file__).resolve().parents[1] / "data" / "px4_sih_sensor_fault.npz"
GOOD = 0x2F | 0x200000  # gyro, accel, compass, barometer, diff pressure, GPS; AHRS
COMPASS, BARO, GPS = 0x4, 0x8, 0x20


def _first_fault(d: np.lib.npyio.NpzFile, v: int) -> tuple[float, int]:
    watch = SensorWatch()
    t, en, he, armed = (d[f"v{v}_{k}"] for k in ("t_s", "enabled", "health", "armed"))
    for i in range(len(t)):
        bad = watch.update(int(en[i]), int(he[i]), float(t[i]), bool(armed[i]))
        if bad:
            return float(t[i]), bad
    return float("nan"), 0


def test_px4_sih_fault_is_found_on_its_vehicle_only() -> None:
    d = np.load(DATA)
    t2, bad2 = _first_fault(d, 2)
    # SYS_STATUS first said compass + barometer unhealthy 5.59 s after the first HEARTBEAT (3.2 s
    # after "MAG #0 failed: TIMEOUT!"); one PERSIST_S later, at the next SYS_STATUS, it is a fault
    t_first_bad = float(d["v2_t_s"][np.argmax((d["v2_health"] & COMPASS) == 0)])
    assert abs(t_first_bad - 5.59) < 0.05
    assert bad2 == COMPASS | BARO
    assert sensor_names(bad2) == ["compass", "barometer"]
    assert t_first_bad + PERSIST_S <= t2 < t_first_bad + PERSIST_S + 0.6
    for v in (1, 3):  # the healthy vehicles of the same flight: none, over the whole flight
        assert _first_fault(d, v)[1] == 0
        assert int(d[f"v{v}_armed"].sum()) > 100  # and they flew: over 50 s armed at 2 Hz


def test_a_blip_is_not_a_fault_and_a_lasting_loss_is() -> None:
    w = SensorWatch()
    assert w.update(GOOD, GOOD, 0.0) == 0
    assert w.update(GOOD, GOOD & ~GPS, 0.5) == 0  # GPS off for 0.9 s, then back
    assert w.update(GOOD, GOOD & ~GPS, 1.4) == 0
    assert w.update(GOOD, GOOD, 1.5) == 0
    assert w.update(GOOD, GOOD & ~GPS, 2.0) == 0  # off again: its 1 s counts from 2.0
    assert w.update(GOOD, GOOD & ~GPS, 2.0 + PERSIST_S - 0.01) == 0
    assert w.update(GOOD, GOOD & ~GPS, 2.0 + PERSIST_S) == GPS


def test_sensors_never_healthy_not_enabled_or_not_watched_are_not_faults() -> None:
    w = SensorWatch()
    # the compass never healthy since the watch began (the vehicle flies without it)
    assert w.update(GOOD, GOOD & ~COMPASS, 0.0) == 0
    assert w.update(GOOD, GOOD & ~COMPASS, 5.0) == 0
    # the barometer not enabled: its health bit means nothing
    assert w.update(GOOD & ~BARO, GOOD & ~COMPASS & ~BARO, 6.0) == 0
    assert w.update(GOOD & ~BARO, GOOD & ~COMPASS & ~BARO, 8.0) == 0
    # a bit outside the estimate's (RC receiver 0x10000, battery 0x2000000) is not watched
    assert not (0x10000 | 0x2000000) & ESTIMATE_MASK
    assert w.update(GOOD | 0x10000, GOOD & ~COMPASS, 9.0) == 0
    assert w.update(GOOD | 0x10000, GOOD & ~COMPASS, 11.0) == 0
    # no SYS_STATUS yet
    assert SensorWatch().update(-1, -1, 0.0) == 0


def test_the_ground_teaches_what_is_healthy_and_is_never_a_fault() -> None:
    w = SensorWatch()
    # on the ground: the GPS healthy once (a fix), then lost for 5 s: no fault
    assert w.update(GOOD, GOOD, 0.0, armed=False) == 0
    assert w.update(GOOD, GOOD & ~GPS, 1.0, armed=False) == 0
    assert w.update(GOOD, GOOD & ~GPS, 6.0, armed=False) == 0
    # armed with it still lost (an autopilot without arming checks): 1 s into the flight, a fault
    assert w.update(GOOD, GOOD & ~GPS, 7.0) == 0
    assert w.update(GOOD, GOOD & ~GPS, 7.0 + PERSIST_S) == GPS
    # landed, disarmed, armed again with the GPS still lost: a fault again 1 s into that flight
    assert w.update(GOOD, GOOD & ~GPS, 20.0, armed=False) == 0
    assert w.update(GOOD, GOOD & ~GPS, 30.0) == 0
    assert w.update(GOOD, GOOD & ~GPS, 30.0 + PERSIST_S) == GPS

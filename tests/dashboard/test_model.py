"""The pure dashboard model: rows in the paper's axes, bounded tracks and histories, health
levels from receiver-side ages, phase marks, command bookkeeping, topology names."""

from __future__ import annotations

import math

import pytest

from coordinator.bus.codec import (
    CommandMsg,
    EventMsg,
    MetricsMsg,
    StateFlags,
    StatusMsg,
    VehicleStateMsg,
)
from coordinator.dashboard.model import HealthLimits, SwarmModel
from coordinator.dashboard.source import FrozenClock, RecordedSource, Scenario
from coordinator.dashboard.topology import describe_topology


def state(vid: str, n: float, e: float, d: float = -2.0, flags: int = 0, seq: int = 0):
    return VehicleStateMsg(vid, seq, 0.0, (n, e, d), (3.0, 4.0, 0.0), (0.0, 0.0, 0.5), flags=flags)


def status(vid: str, hb: float = 0.1, battery: float = 0.9) -> StatusMsg:
    return StatusMsg(vid, 0, 0.0, "OFFBOARD", True, "px4", hb, 50.0, battery_frac=battery)


def test_state_becomes_a_row_in_paper_axes() -> None:
    clock = FrozenClock(10.0)
    m = SwarmModel("s", clock=clock)
    m.on_state(state("2", 1.5, -0.5, d=-3.0))
    m.on_state(state("1", 0.0, 0.0))
    clock.t_s = 10.25
    v = m.snapshot()
    assert [r.vehicle_id for r in v.rows] == ["1", "2"]  # numeric order, not arrival order
    r = v.row("2")
    assert r is not None
    assert r.pos_m == (1.5, -0.5)
    assert r.alt_m == pytest.approx(3.0)
    assert r.speed_mps == pytest.approx(5.0)  # hypot(3, 4)
    assert r.state_age_s == pytest.approx(0.25)
    assert v.centroid_m == pytest.approx((0.75, -0.25))  # mean when metrics carry none


def test_tracks_are_bounded_and_skip_tiny_moves() -> None:
    m = SwarmModel("s", clock=FrozenClock(0.0), track_len=50, track_min_step_m=0.1)
    for k in range(200):
        m.on_state(state("1", 0.2 * k, 0.0, seq=k))
    for k in range(10):
        m.on_state(state("1", 0.2 * 199 + 0.001 * k, 0.0))  # below the step: not appended
    t = m.snapshot().tracks["1"]
    assert len(t) == 50
    assert t[-1] == pytest.approx((0.2 * 199, 0.0))
    assert t[0] == pytest.approx((0.2 * 150, 0.0))


def test_health_levels_from_receiver_ages_battery_failsafe_and_liveliness() -> None:
    clock = FrozenClock(0.0)
    lim = HealthLimits()
    m = SwarmModel("s", clock=clock, limits=lim)
    for vid in "12345":
        m.on_state(state(vid, 0, 0))
    m.on_status(status("1"))
    m.on_status(status("2", battery=0.3))  # warn: below 0.35
    m.on_status(status("3", hb=2.5))  # hb 2.5 + 0.6 s since receipt > 3 -> bad
    m.on_state(state("4", 0, 0, flags=StateFlags.FAILSAFE))
    clock.t_s = 0.3
    m.on_state(state("1", 0, 0))
    m.on_state(state("2", 0, 0))
    m.on_state(state("4", 0, 0, flags=StateFlags.FAILSAFE))
    m.on_alive("5", True)
    m.on_alive("5", False)
    clock.t_s = 0.6
    health = {r.vehicle_id: r.health for r in m.snapshot().rows}
    # 3 and 5 have a state 0.6 s old (> 0.5 s): at least warn
    assert health == {"1": "ok", "2": "warn", "3": "bad", "4": "bad", "5": "lost"}
    clock.t_s = 0.3 + lim.lost_after_s + 0.01
    assert {r.health for r in m.snapshot().rows} == {"lost"}


def test_metrics_history_phase_marks_and_extended_fields() -> None:
    clock = FrozenClock(0.0)
    m = SwarmModel("s", clock=clock, history_s=5.0)
    for k in range(10):
        clock.t_s = float(k)
        m.on_metrics(
            MetricsMsg(
                seq=k,
                stamp_s=123.0 + k,  # the sender's clock is ignored for history times
                vehicle_err_m={"1": 3.0, "2": 4.0},
                edge_err_m={("1", "2"): 1.0},
                centroid_err_m=0.5 * k,
                lambda2=2.0,
                centroid_m=(1.0, 2.0),
                reference_m=(1.5, 2.5),
                desired_m={"1": (0.0, 1.0)},
                edges=(("1", "2"), ("2", "1")),
                leader="1",
                phase="form" if k < 6 else "track",
            )
        )
    v = m.snapshot()
    assert [t for t, _, _ in v.formation_err_hist] == [4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    _, mx, rms = v.formation_err_hist[-1]
    assert mx == 4.0
    assert rms == pytest.approx(math.sqrt((9 + 16) / 2))
    assert v.centroid_err_hist[-1] == (9.0, 4.5)
    assert v.phase_marks == ((0.0, "form"), (6.0, "track"))
    assert v.phase == "track"
    assert v.centroid_m == (1.0, 2.0) and v.reference_m == (1.5, 2.5)
    assert v.desired_m == {"1": (0.0, 1.0)}
    assert v.edges == (("1", "2"), ("2", "1")) and v.leader == "1"
    assert v.row("1") is not None and v.row("1").is_leader  # type: ignore[union-attr]
    assert len(m.error_history("2")) == 10


def test_plain_metrics_without_extended_fields_fall_back() -> None:
    m = SwarmModel("s", clock=FrozenClock(1.0))
    m.on_state(state("1", 2.0, 0.0))
    m.on_state(state("2", 0.0, 2.0))
    m.on_metrics(MetricsMsg(seq=1, stamp_s=0.0, edge_err_m={("1", "2"): 0.2}, lambda2=1.0))
    v = m.snapshot()
    assert v.edges == (("1", "2"),)  # from the edge errors
    assert v.centroid_m == (1.0, 1.0)
    assert v.reference_m is None and v.desired_m == {} and v.phase == ""


def test_command_replies_update_the_command_record() -> None:
    m = SwarmModel("s", clock=FrozenClock(5.0))
    m.on_command_sent(CommandMsg("land", "dash-1", {}))
    assert m.command("dash-1").state == "sent"  # type: ignore[union-attr]
    m.on_event(EventMsg("accepted", "dash-1"))
    m.on_event(EventMsg("failed", "dash-1", "vehicle 2 refused"))
    m.on_event(EventMsg("done", "other-7"))  # someone else's command: logged, not recorded
    rec = m.command("dash-1")
    assert rec is not None and (rec.state, rec.detail) == ("failed", "vehicle 2 refused")
    v = m.snapshot()
    assert v.events_total == 4
    assert [e.state for e in v.events] == ["sent", "accepted", "failed", "done"]
    assert "land failed: vehicle 2 refused" in v.events[2].text


def test_event_log_is_bounded_but_counts_everything() -> None:
    m = SwarmModel("s", clock=FrozenClock(0.0), max_events=20)
    for k in range(75):
        m.on_event(EventMsg("info", "", f"e{k}"))
    v = m.snapshot()
    assert len(v.events) == 20 and v.events_total == 75
    assert v.events[-1].text.endswith("e74")


def test_recorded_source_replays_the_scenario_deterministically() -> None:
    sc = Scenario(n_vehicles=5)
    a, b = RecordedSource(sc), RecordedSource(sc)
    ma, mb = SwarmModel("r", clock=a.clock), SwarmModel("r", clock=b.clock)
    a.start(ma)
    b.start(mb)
    va, vb = ma.snapshot(), mb.snapshot()
    assert va == vb
    assert va.now_s == sc.duration_s
    assert [t for t, _ in va.phase_marks] == [0.0, sc.t_form_s, sc.t_track_s]
    assert {r.vehicle_id: r.health for r in va.rows} == {
        "1": "ok",
        "2": "ok",
        "3": "warn",
        "4": "ok",
        "5": "lost",
    }
    assert va.lambda2 == pytest.approx(2 - 2 * math.cos(2 * math.pi / 5))
    # formation converged: the max error fell by more than 20x from the start of 'form'
    first, last = va.formation_err_hist[0][1], va.formation_err_hist[-1][1]
    assert last < first / 20
    # the centroid error shown is |p_c - p_ref| of the last metrics
    assert va.centroid_err_hist[-1][1] == pytest.approx(va.centroid_err_m)


@pytest.mark.parametrize(
    ("edges", "name"),
    [
        ([("1", "2"), ("2", "1"), ("2", "3"), ("3", "2")], "chain"),
        ([(a, b) for a in "123" for b in "123" if a != b], "complete"),
        (
            [
                ("1", "2"),
                ("2", "1"),
                ("2", "3"),
                ("3", "2"),
                ("3", "4"),
                ("4", "3"),
                ("4", "1"),
                ("1", "4"),
            ],
            "cycle",
        ),
        ([("2", "1"), ("3", "2"), ("4", "3"), ("1", "4")], "directed_cycle"),
        ([("1", "2"), ("2", "1"), ("1", "3"), ("3", "1"), ("1", "4"), ("4", "1")], "star"),
        ([("1", "2"), ("2", "1")], "complete"),
        ([("1", "2"), ("3", "4")], "custom (disconnected)"),
        ([], "none"),
    ],
)
def test_describe_topology(edges: list[tuple[str, str]], name: str) -> None:
    ids = sorted({v for e in edges for v in e}) or ["1"]
    assert describe_topology(ids, tuple(edges)) == name

"""The runtime's per-vehicle Agent computes the vectorised laws' commands, vehicle by vehicle.

One :class:`coordinator.runtime.agent.Agent` per vehicle, each with a VehicleIO whose ``state()``
returns a real :class:`coordinator.link.translate.VehicleState` (NED, as the MAVLink link builds
it) and whose ``send`` records ``(q_wxyz, thrust_norm)``; every agent publishes its
:class:`VehicleStateMsg` into one :class:`LatestStore` (what the Zenoh subscriptions fill), on a
:class:`ManualClock`. A first cycle lets every vehicle publish; in the second (law B: in tree
order, so that each follower reads its parent's ``xi_dot`` of this cycle) the roll and pitch
targets (decoded from the sent quaternion) and the thrust must equal
``LawA/LawB(...)`` + :func:`coordinator.law.outer.attitude_target` on the same states to 1e-9,
and law B's published ``xi``/``xi_dot`` must equal the vectorised law's.

Delivery ``"object"`` puts the published message itself into the store (an in-process hand-over);
``"wire"`` sends it through the bus codec (``decode(encode(msg))``), as Zenoh delivers it. The
codec carries vectors as float32, so on the wire the test states are float32 numbers (exact on
the wire) and law B's ``xi``/``xi_dot`` (computed in float64 from slots such as the triangle's
sqrt(3)/3) arrive rounded to float32: that difference is bounded separately below.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from coordinator.bus.codec import SetpointMsg, VehicleStateMsg, decode, encode
from coordinator.law import formation as F
from coordinator.law import topologies as G
from coordinator.law.frames import quat_wxyz_to_euler
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains
from coordinator.law.graph import Graph
from coordinator.law.law_a import LawA
from coordinator.law.law_b import LawB
from coordinator.law.outer import OuterGains, attitude_target
from coordinator.law.reference import RefSample
from coordinator.law.swarm import LawOutput
from coordinator.link.translate import VehicleState
from coordinator.runtime.agent import Agent, LawSettings, VehicleIO
from coordinator.runtime.clock import ManualClock
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore

TOL = 1e-9
ALT_M = 2.0
G0 = 9.81


def _settings(kind: str) -> LawSettings:
    return LawSettings(
        kind=kind, a=LawAGains(), b=LawBGains(), inner=InnerLoop(), outer=OuterGains(),
        altitude_m=ALT_M, g_mps2=G0,
    )  # fmt: skip


def _reference(rng: np.random.Generator) -> Callable[[float], RefSample]:
    """A moving centroid reference: a ramp plus a sinusoid (non-zero pos, vel and acc)."""
    p0, v0 = rng.uniform(-2, 2, 2), rng.uniform(-0.3, 0.3, 2)
    amp, w = rng.uniform(0.1, 0.5, 2), 0.7

    def sample(t: float) -> RefSample:
        return RefSample(
            p0 + v0 * t + amp * np.sin(w * t),
            v0 + amp * w * np.cos(w * t),
            -amp * w * w * np.sin(w * t),
        )

    return sample


@dataclass
class _Swarm:
    """Agents over one store and clock, with the vehicles' states (paper axes) they read."""

    agents: list[Agent]
    clock: ManualClock
    store: LatestStore[str, VehicleStateMsg]
    sent: dict[int, list[tuple[tuple[float, float, float, float], float]]]
    published: dict[int, list[VehicleStateMsg]]
    setpoints: dict[int, list[SetpointMsg]]
    pos_m: np.ndarray  # (N, 3) paper axes (x north, y east, z up)
    vel_mps: np.ndarray  # (N, 3)
    euler_rad: np.ndarray  # (N, 3) roll, pitch, yaw


def _states(
    rng: np.random.Generator, slots: np.ndarray, ref: RefSample, scale: float, wire: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random states about the formation at the reference: ``scale`` metres off the slots
    (and the centroid ``scale`` off the reference), velocities ``scale`` m/s off the reference's."""
    n = len(slots)
    pos = np.zeros((n, 3))
    pos[:, :2] = ref.pos_m + slots + rng.normal(0.0, scale, (n, 2)) + rng.normal(0, scale, 2)
    pos[:, 2] = ALT_M + rng.normal(0.0, 0.3, n)
    vel = rng.normal(0.0, scale, (n, 3))
    vel[:, :2] += ref.vel_mps
    euler = np.column_stack(
        [rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), rng.uniform(-math.pi, math.pi, n)]
    )
    if wire:  # states the float32 wire carries exactly
        pos, vel, euler = (a.astype(np.float32).astype(float) for a in (pos, vel, euler))
    return pos, vel, euler


def _build(
    graph: Graph,
    formation: F.Formation,
    kind: str,
    reference: Callable[[float], RefSample],
    rng: np.random.Generator,
    scale: float,
    delivery: str,
) -> _Swarm:
    n = graph.n
    ids = [str(k + 1) for k in range(n)]
    clock = ManualClock(100.0)
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    sent: dict[int, list[tuple[tuple[float, float, float, float], float]]] = {
        k: [] for k in range(n)
    }
    published: dict[int, list[VehicleStateMsg]] = {k: [] for k in range(n)}
    setpoints: dict[int, list[SetpointMsg]] = {k: [] for k in range(n)}
    t_ref = 7.3 + 2 * 0.02  # the reference time of the measured (second) cycle
    slots = formation.centred(graph.centroid_weights()).slots_m
    pos, vel, euler = _states(rng, slots, reference(t_ref), scale, delivery == "wire")
    swarm = _Swarm([], clock, store, sent, published, setpoints, pos, vel, euler)

    def deliver(msg: VehicleStateMsg) -> VehicleStateMsg:
        if delivery == "object":
            return msg
        out = decode(encode(msg))
        assert isinstance(out, VehicleStateMsg)
        return out

    plan = Plan(
        graph, formation, _settings(kind), reference=reference, ref_t0_s=clock.now_s() - 7.3
    )
    for k in range(n):

        def state(k: int = k) -> VehicleState:
            t = clock.now_s() - 0.004  # telemetry received 4 ms before the cycle
            p, v = swarm.pos_m[k], swarm.vel_mps[k]
            return VehicleState(
                system_id=k + 1,
                pos_ned_m=(float(p[0]), float(p[1]), float(-p[2])),
                vel_ned_mps=(float(v[0]), float(v[1]), float(-v[2])),
                euler_rad=tuple(float(a) for a in swarm.euler_rad[k]),  # type: ignore[arg-type]
                t_position_s=t,
                t_attitude_s=t,
            )

        def send(q: tuple[float, float, float, float], thrust: float, k: int = k) -> None:
            sent[k].append((q, thrust))

        def publish_state(msg: VehicleStateMsg, k: int = k) -> None:
            published[k].append(msg)
            store.put(msg.vehicle_id, deliver(msg), clock.now_s())

        agent = Agent(
            k, ids, plan, VehicleIO(state=state, send=send), store, clock, publish_state,
            lambda sp, k=k: setpoints[k].append(sp), 50.0,
        )  # fmt: skip
        swarm.agents.append(agent)
    return swarm


def _law(graph: Graph, formation: F.Formation, kind: str) -> LawA | LawB:
    st = _settings(kind)
    if kind == "A":
        return LawA(graph, formation, st.a, st.inner, st.g_mps2)
    return LawB(graph, formation, st.b, st.inner.tilt_max_rad, st.g_mps2)


def _cycle(swarm: _Swarm, order: tuple[int, ...]) -> None:
    swarm.clock.advance(0.02)
    for k in order:
        assert swarm.agents[k].step(swarm.clock.now_s()) is True


def _expected(
    swarm: _Swarm, law: LawA | LawB, ref: RefSample
) -> tuple[LawOutput, np.ndarray, np.ndarray, np.ndarray]:
    """The vectorised law and outer loop on the swarm's states: (output, roll, pitch, thrust)."""
    out = law(swarm.pos_m[:, :2], swarm.vel_mps[:, :2], ref)
    e = swarm.euler_rad
    tgt = attitude_target(
        out.acc_cmd_mps2, e[:, 2], swarm.pos_m[:, 2], swarm.vel_mps[:, 2], ALT_M, e[:, 0], e[:, 1],
        OuterGains(), G0, yaw_d_rad=e[:, 2],
    )  # fmt: skip
    return out, tgt.roll_rad, tgt.pitch_rad, tgt.thrust_norm


def _run_case(
    graph: Graph, formation: F.Formation, kind: str, seed: int, scale: float, delivery: str
) -> tuple[_Swarm, LawOutput, np.ndarray, np.ndarray]:
    """Two cycles; returns the swarm, the vectorised output, the agents' (roll, pitch, thrust)
    (N, 3) and the expected ones."""
    rng = np.random.default_rng(seed)
    reference = _reference(rng)
    swarm = _build(graph, formation, kind, reference, rng, scale, delivery)
    order = graph.tree_order() if kind == "B" else tuple(range(graph.n))
    _cycle(swarm, order)  # every vehicle publishes once
    stale_before = [a.stats.stale_neighbour for a in swarm.agents]
    _cycle(swarm, order)
    # the measured cycle used every neighbour (none missing or stale)
    assert [a.stats.stale_neighbour for a in swarm.agents] == stale_before
    leader = swarm.agents[graph.leader]
    assert leader.plan.ref_t0_s is not None
    ref = reference(swarm.clock.now_s() - leader.plan.ref_t0_s)
    out, roll, pitch, thrust = _expected(swarm, _law(graph, formation, kind), ref)
    got = np.array(
        [
            [*quat_wxyz_to_euler(np.array(swarm.sent[k][-1][0]))[:2], swarm.sent[k][-1][1]]
            for k in range(graph.n)
        ]
    )
    return swarm, out, got, np.column_stack([roll, pitch, thrust])


GRAPHS = {
    "paper_cycle": (G.directed_cycle(3), F.paper_triangle(1.0)),
    "paper_chain": (G.chain(3), F.paper_triangle(1.0)),
    "random6": (G.random_connected(6, np.random.default_rng(11), p_extra=0.3), F.polygon(6, 2.0)),
    # directed and unbalanced: centroid weights (0.12, 0.09, 0.36, 0.08, 0.07, 0.29), tree depth 3
    "random6_directed": (
        G.random_connected(6, np.random.default_rng(5), p_extra=0.3, directed=True),
        F.polygon(6, 2.0),
    ),
}


@pytest.mark.parametrize("scale", [0.05, 2.0], ids=["near", "saturated"])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", list(GRAPHS))
@pytest.mark.parametrize("kind", ["A", "B"])
def test_agent_commands_equal_the_vectorised_law(
    kind: str, name: str, seed: int, scale: float
) -> None:
    graph, formation = GRAPHS[name]
    swarm, out, got, want = _run_case(graph, formation, kind, seed, scale, "object")
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
    # the setpoint messages carry the law's own acceleration command
    acc = np.array([swarm.setpoints[k][-1].acc_cmd_mps2 for k in range(graph.n)])
    np.testing.assert_allclose(acc, out.acc_cmd_mps2, rtol=0, atol=TOL)
    if kind == "B":
        assert out.xi is not None and out.xi_dot is not None
        xi = np.array([swarm.published[k][-1].xi for k in range(graph.n)])
        xi_dot = np.array([swarm.published[k][-1].xi_dot for k in range(graph.n)])
        np.testing.assert_allclose(xi, out.xi, rtol=0, atol=TOL)
        np.testing.assert_allclose(xi_dot, out.xi_dot, rtol=0, atol=TOL)
    # the "saturated" cases drive the law's own bounds, the "near" ones stay linear
    assert _saturated(swarm, out, kind) == (scale > 1.0)


def _saturated(swarm: _Swarm, out: LawOutput, kind: str) -> bool:
    """Law A: a separated saturation active (``|k_vel v| > m_vel`` or ``|k_pos e| > m_pos``);
    law B: an acceleration clipped to ``g tan(tilt_max)``."""
    st = swarm.agents[0].plan.settings
    if kind == "A":
        v = swarm.vel_mps[:, :2]
        e = out.consensus_err_m
        return bool(
            (np.abs(st.a.k_vel * v) > st.a.m_vel).any()
            or (np.abs(st.a.k_pos * e) > st.a.m_pos).any()
        )
    limit = st.g_mps2 * math.tan(st.inner.tilt_max_rad)
    return bool((np.linalg.norm(out.acc_cmd_mps2, axis=-1) > limit * (1 - 1e-12)).any())


@pytest.mark.parametrize("name", list(GRAPHS))
@pytest.mark.parametrize("kind", ["A", "B"])
def test_agent_commands_through_the_bus_codec(kind: str, name: str) -> None:
    """As Zenoh delivers: the codec's float32 vectors. Law A reads positions only, exact on the
    wire here: 1e-9. Law B reads xi and xi_dot, rounded to float32 (relative 2^-24 = 6e-8): the
    roll/pitch error stays below 1e-6 rad, and it is that rounding (not a disagreement of the
    maths): the same states delivered as objects agree to 1e-9 (test above)."""
    graph, formation = GRAPHS[name]
    for seed in range(3):
        _, _, got, want = _run_case(graph, formation, kind, seed, 2.0, "wire")
        err = np.abs(got - want).max()
        if kind == "A":
            assert err < TOL
        else:
            assert err < 1e-6


@pytest.mark.parametrize("directed", [False, True], ids=["undirected", "directed"])
@pytest.mark.parametrize("kind", ["A", "B"])
def test_a_batch_of_forty_agents_equals_the_vectorised_law(kind: str, directed: bool) -> None:
    """Forty agents stepped together (:meth:`Agent.step_many`: one kernel call on arrays) on
    static states and a fixed reference: after N + 2 cycles (law B's followers read their
    parent's ``xi_dot`` of the previous cycle, which settles down the tree one level a cycle)
    their attitude targets equal the vectorised law's to 1e-9, the leader's included."""
    rng = np.random.default_rng(21 if directed else 22)
    graph = G.directed_cycle(40) if directed else G.cycle(40)
    formation = F.grid(40, 2.0)
    ref0 = RefSample(np.array([0.7, -0.4]), np.zeros(2), np.zeros(2))
    swarm = _build(graph, formation, kind, lambda t: ref0, rng, 2.0, "object")
    for _ in range(graph.n + 2):
        swarm.clock.advance(0.02)
        assert Agent.step_many(swarm.agents, swarm.clock.now_s()) == [True] * graph.n
    out, roll, pitch, thrust = _expected(swarm, _law(graph, formation, kind), ref0)
    got = np.array(
        [
            [*quat_wxyz_to_euler(np.array(swarm.sent[k][-1][0]))[:2], swarm.sent[k][-1][1]]
            for k in range(graph.n)
        ]
    )
    np.testing.assert_allclose(got, np.column_stack([roll, pitch, thrust]), rtol=0, atol=TOL)
    lead = swarm.setpoints[graph.leader][-1]
    assert np.abs(lead.leader_u_mps2).max() > 1e-3  # the leader's centroid input is in it
    assert _saturated(swarm, out, kind)

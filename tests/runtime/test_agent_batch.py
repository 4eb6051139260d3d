"""A batch of agents through the kernel on arrays equals the agents stepped one at a time.

Forty vehicles on a random connected graph (directed and undirected), law A and law B, random
own states (some saturating the law's bounds), every vehicle's published state in one store with
a fifth of them stale (older than STALE_S), a formation transition running: :meth:`Agent.step_many`
over all forty (at least ``kernel.VECTOR_MIN`` rows: the kernel evaluates them once on ``(k,)``
arrays, :data:`coordinator.law.ops.ARRAYS`) must send the attitude target (quaternion, thrust)
and publish the state and setpoint that :meth:`Agent.step` (a batch of one: Python floats,
``ops.FLOATS``) gives for the same inputs, to 1e-12, the leader included. The sinks record
without writing into the store, so both read the same neighbours. An agent whose link raises
gets its exception back while the others still run.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from coordinator.bus.codec import SetpointMsg, VehicleStateMsg
from coordinator.law import formation as F
from coordinator.law import topologies as G
from coordinator.law.gains import InnerLoop, LawAGains, LawBGains
from coordinator.law.kernel import VECTOR_MIN
from coordinator.law.outer import OuterGains
from coordinator.law.reference import Constant
from coordinator.link.translate import VehicleState
from coordinator.runtime.agent import STALE_S, Agent, LawSettings, VehicleIO
from coordinator.runtime.clock import ManualClock
from coordinator.runtime.plan import Plan
from coordinator.runtime.store import LatestStore

N = 40


def _world(kind: str, directed: bool, seed: int) -> tuple[Plan, list[str], LatestStore, list]:
    rng = np.random.default_rng(seed)
    g = G.random_connected(N, rng, p_extra=0.08, directed=directed)
    settings = LawSettings(kind, LawAGains(), LawBGains(), InnerLoop(), OuterGains(), 2.0)
    plan = Plan(g, F.grid(N, 2.0), settings, Constant(np.zeros(2)).sample, 0.0)
    plan.set_formation(F.polygon(N, 12.0), now_s=9.0, transition_s=3.0)  # mid-way at t = 10.5
    ids = [str(k + 1) for k in range(N)]
    store: LatestStore[str, VehicleStateMsg] = LatestStore()
    now = 10.5
    for vid in ids:
        msg = VehicleStateMsg(
            vid, 3, now - 0.02, tuple(rng.normal(0, 5, 3)), tuple(rng.normal(0, 1, 3)),
            (0.0, 0.0, 0.1), tuple(rng.normal(0, 2, 2)), tuple(rng.normal(0, 2, 2)),
        )  # fmt: skip
        stale = rng.random() < 0.2
        store.put(vid, msg, now - (STALE_S + 0.1 if stale else 0.01))
    own = []
    for k in range(N):
        scale = 8.0 if k % 3 == 0 else 0.3  # every third saturates
        own.append(
            VehicleState(
                system_id=k + 1,
                pos_ned_m=tuple(rng.normal(0, scale, 3)),  # type: ignore[arg-type]
                vel_ned_mps=tuple(rng.normal(0, scale, 3)),  # type: ignore[arg-type]
                euler_rad=(
                    float(rng.normal(0, 0.1)),
                    float(rng.normal(0, 0.1)),
                    float(rng.uniform(-math.pi, math.pi)),
                ),
                t_position_s=now - 0.003,
                t_attitude_s=now - 0.004,
                armed=bool(k % 2),
            )
        )
    return plan, ids, store, own


def _agents(plan: Plan, ids: list[str], store: LatestStore, own: list, record: dict) -> list:
    clock = ManualClock(10.5)
    agents = []
    for k in range(N):
        record[k] = {"sent": [], "state": [], "setpoint": []}

        def send(q: tuple, t: float, k: int = k) -> None:
            if k == 7 and record.get("fail_7"):
                raise OSError("link gone")
            record[k]["sent"].append((q, t))

        agents.append(
            Agent(
                k, ids, plan, VehicleIO(lambda k=k: own[k], send), store, clock,
                lambda m, k=k: record[k]["state"].append(m),
                lambda m, k=k: record[k]["setpoint"].append(m),
            )
        )  # fmt: skip
    return agents


def _flat(m: VehicleStateMsg | SetpointMsg) -> np.ndarray:
    vals: list[float] = []
    for name, v in vars(m).items():
        if name in ("vehicle_id",):
            continue
        vals.extend(v if isinstance(v, tuple) else [float(v)])
    return np.array(vals, dtype=float)


@pytest.mark.parametrize("directed", [False, True], ids=["undirected", "directed"])
@pytest.mark.parametrize("kind", ["A", "B"])
def test_a_batch_on_arrays_equals_one_agent_at_a_time(kind: str, directed: bool) -> None:
    plan, ids, store, own = _world(kind, directed, seed=3 if directed else 4)
    scalar: dict = {}
    vector: dict = {}
    a_s = _agents(plan, ids, store, own, scalar)
    a_v = _agents(plan, ids, store, own, vector)
    for a in a_s:
        assert a.step(10.5) is True
    res = Agent.step_many(a_v, 10.5)
    assert res == [True] * N
    leader = plan.graph.leader
    nonzero = 0
    for k in range(N):
        (q_s, t_s), (q_v, t_v) = scalar[k]["sent"][0], vector[k]["sent"][0]
        np.testing.assert_allclose(q_v, q_s, rtol=0, atol=1e-12)
        assert abs(t_v - t_s) <= 1e-12
        np.testing.assert_allclose(
            _flat(vector[k]["state"][0]), _flat(scalar[k]["state"][0]), rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            _flat(vector[k]["setpoint"][0]), _flat(scalar[k]["setpoint"][0]), rtol=0, atol=1e-12
        )
        nonzero += abs(q_s[1]) + abs(q_s[2]) > 1e-3  # the law really tilts them
    assert nonzero > N // 2
    # the stale fifth of the store was seen by both paths the same way
    assert sum(a.stats.stale_neighbour for a in a_v) == sum(a.stats.stale_neighbour for a in a_s)
    assert sum(a.stats.stale_neighbour for a in a_s) > 0
    assert a_v[leader].is_leader


def test_small_batches_run_on_floats_and_errors_stay_per_agent() -> None:
    plan, ids, store, own = _world("A", False, seed=5)
    rec: dict = {"fail_7": True}
    agents = _agents(plan, ids, store, own, rec)
    res = Agent.step_many(agents, 10.5)
    assert isinstance(res[7], OSError)
    assert all(r is True for k, r in enumerate(res) if k != 7)
    assert len(rec[7]["sent"]) == 0 and all(len(rec[k]["sent"]) == 1 for k in range(N) if k != 7)
    # fewer than VECTOR_MIN agents: the kernel runs them row by row (same results)
    few = agents[8 : 8 + VECTOR_MIN - 1]
    assert Agent.step_many(few, 10.5) == [True] * len(few)
    # no state -> False, and the others of the batch still run
    own[3] = VehicleState(system_id=4)
    assert Agent.step_many(agents, 10.5)[3:5] == [False, True]
    assert agents[3].stats.skipped_no_state == 1
    # a non-finite attitude is no state either (it would stay in the disturbance observer)
    own[3] = dataclasses.replace(own[4], euler_rad=(math.nan, 0.0, 0.0))
    assert Agent.step_many(agents, 10.5)[3:5] == [False, True]
    assert agents[3].stats.skipped_no_state == 2

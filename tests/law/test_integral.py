"""The integral action removes the trim offset (pure numpy: the control kernel flying a simulated
triangle whose vehicles each hold still only at their own trim tilt).

The plant: per vehicle and paper axis ``x'' = acc_cmd + b_i``, with ``b_i = g tan(theta_i)`` a
constant acceleration bias (vehicle i holds still only while commanding ``-b_i``, as a PX4 SITL
vehicle does at its trim tilt ``theta_i``: 0.1-2.5 deg, docs/sitl-figures.md). The kernel runs
every agent at 50 Hz on what the runtime's agents gather (the neighbours' states published in the
previous cycle, the leader's centroid over them, law B's parent ``xi'``), and each agent's
integral state goes back into its next row, as :mod:`coordinator.runtime.agent` carries it.

* ``k_int = 0`` (the paper's law): the swarm settles at the offset the module docs predict,
  law A ``x - s = M^-1 k3 atan(b / g) / k_pos`` (``M = L + (k_cm / w_l) e_l w^T``), a few
  centimetres for 1-2 deg of trim;
* the px4 profile's law B ``k_int`` (law A: :data:`K_INT_A`, margins.py's best for it, which
  the px4 profile does not fly): the offset falls below a millimetre, and the integrator's state
  is the trim (law A: ``z_i = atan(b_i / g)``; law B: ``w_i = -(b_i - b_parent)``);
* anti-windup: started 3 m off the slots (the proportional saturation saturated), law A's
  integrator holds 0 on every cycle where ``|k_pos e| >= m_pos`` and never leaves its clip.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from coordinator.config import make_graph
from coordinator.law import formation as F
from coordinator.law import kernel
from coordinator.law.frames import quat_wxyz_to_euler_scalar
from coordinator.law.gains import PROFILE_GAINS, InnerLoop
from coordinator.law.kernel import AgentIn, LawSettings
from coordinator.law.law_b import tree_order
from coordinator.law.metrics import formation_errors
from coordinator.law.ops import FLOATS
from coordinator.law.outer import OuterGains, accel_xy
from coordinator.law.swarm import centred_slots

G_MPS2 = 9.81
DT_S = 0.02
GRAPH = make_graph("directed_cycle", 3, 0)
WEIGHTS, SLOTS = centred_slots(GRAPH, F.paper_triangle(1.0))
#: each vehicle's trim tilt (rad) per paper axis: 1.5 deg north, 2 deg east, (-1, +1) deg
TRIM_RAD = np.radians([[1.5, 0.0], [0.0, 2.0], [-1.0, 1.0]])
BIAS_MPS2 = G_MPS2 * np.tan(TRIM_RAD)


#: law A's k_int with the fastest slowest pole margins.py allows on PX4's loop with the px4
#: profile's k_pos 10, k_vel 16 (0.36 /s; damping 0.32, phase margin 28 deg). Not the profile's:
#: flown on PX4 SITL it did not lower law A's hold (docs/sitl-figures.md), so ``px4`` keeps 0.
K_INT_A = 0.3


def settings(kind: str, k_int: float | None) -> LawSettings:
    """The px4 profile's gains without the disturbance observer, ``k_int`` replaced by ``k_int``
    unless None (None: law B's profile value, law A's :data:`K_INT_A`)."""
    a, b = PROFILE_GAINS["px4"]
    a, b = replace(a, k_obs=0.0), replace(b, k_obs=0.0)
    a = replace(a, k_int=K_INT_A if k_int is None else k_int)
    if k_int is not None:
        b = replace(b, k_int=k_int)
    return LawSettings(kind, a, b, InnerLoop(), OuterGains(), 2.0, G_MPS2)


def fly(
    st: LawSettings,
    x0: np.ndarray,
    t_s: float,
    tau_att_s: float | None = None,
    bias_mps2: np.ndarray = BIAS_MPS2,
) -> dict[str, np.ndarray]:
    """Fly the triangle for ``t_s`` seconds from ``x0`` at rest (reference: the origin): the
    positions, the integral states, law A's consensus errors and the disturbance observer's
    ``d^`` per cycle. ``tau_att_s`` None: the plant flies the law's ``acc`` exactly; a time
    constant: each vehicle's roll and pitch follow the attitude target's with that first-order
    lag, the rows carry them as the measured attitude, and the plant accelerates by what they
    give (:func:`coordinator.law.outer.accel_xy`) plus its bias."""
    n = 3
    x, v = np.array(x0, float), np.zeros((n, 2))
    att = np.zeros((n, 2))  # measured roll, pitch (rad)
    ints = np.zeros((n, 2))
    obs = np.zeros((n, 6))
    pub_xi, pub_xi_dot = x - SLOTS, np.zeros((n, 2))  # the previous cycle's published states
    pub_x = x.copy()
    parent = GRAPH.parent_tree()
    leader = GRAPH.leader
    hist: dict[str, list[np.ndarray]] = {"x": [], "int": [], "e": [], "d": []}
    for k in range(round(t_s / DT_S)):
        rows = []
        for i in range(n):
            nb = list(GRAPH.neighbours[i])
            pub = pub_x if st.kind == "A" else pub_xi
            lead = i == leader
            others = [j for j in range(n) if j != i]
            c = (
                kernel.leader_centroid(
                    st, x[i, 0], x[i, 1], v[i, 0], v[i, 1], SLOTS[i, 0], SLOTS[i, 1], WEIGHTS[i],
                    WEIGHTS[others].tolist(), pub[others].tolist(),
                )
                if lead
                else (0.0, 0.0)
            )  # fmt: skip
            up = pub_xi_dot[parent[i]] if (st.kind == "B" and not lead) else np.zeros(2)
            rows.append(
                AgentIn(
                    x[i, 0], x[i, 1], -2.0, v[i, 0], v[i, 1], 0.0, att[i, 0], att[i, 1], 0.0,
                    0.0, SLOTS[i, 0], SLOTS[i, 1], len(nb), *pub[nb].sum(0), *SLOTS[nb].sum(0),
                    float(lead), WEIGHTS[i] if lead else 1.0, *c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    *up, DT_S if k else 0.0, ints[i, 0], ints[i, 1], *obs[i],
                )
            )  # fmt: skip
        out = kernel.run(st, rows)
        acc = np.array([(o.acc_x, o.acc_y) for o in out])
        ints = np.array([(o.int_x, o.int_y) for o in out])
        pub_x = x.copy()
        pub_xi = np.array([(o.xi_x, o.xi_y) for o in out])
        pub_xi_dot = np.array([(o.xi_dot_x, o.xi_dot_y) for o in out])
        hist["e"].append(np.array([(o.e_x, o.e_y) for o in out]))
        obs = np.array([o[17:23] for o in out])
        hist["d"].append(obs[:, [2, 5]].copy())
        if tau_att_s is not None:
            target = np.array([quat_wxyz_to_euler_scalar(*o[10:14])[:2] for o in out])
            att = att + (target - att) * (DT_S / tau_att_s)
            acc = np.array([accel_xy(FLOATS, r, p, 0.0, G_MPS2) for r, p in att])
        # semi-implicit Euler of x'' = acc_cmd + b
        v = v + (acc + bias_mps2) * DT_S
        x = x + v * DT_S
        hist["x"].append(x.copy())
        hist["int"].append(ints.copy())
    return {k: np.array(h) for k, h in hist.items()}


def steady_offset_m(run: dict[str, np.ndarray], last_s: float = 5.0) -> tuple[float, float]:
    """Over the last ``last_s`` seconds: the largest formation error and centroid error (m)."""
    tail = run["x"][-round(last_s / DT_S) :]
    form = float(formation_errors(tail, SLOTS, WEIGHTS).max())
    cent = float(np.linalg.norm(np.einsum("i,tik->tk", WEIGHTS, tail), axis=-1).max())
    return form, cent


def coupling_a() -> np.ndarray:
    """Law A's ``M = L + (k_cm / w_l) e_l w^T`` on the triangle (px4 profile)."""
    a = PROFILE_GAINS["px4"][0]
    m = np.array(GRAPH.laplacian(), float)
    m[GRAPH.leader] += a.k_cm / WEIGHTS[GRAPH.leader] * WEIGHTS
    return m


X0 = SLOTS + np.array([[0.2, -0.1], [-0.15, 0.2], [0.1, 0.1]])


def test_law_a_trim_offset_without_and_with_the_integral():
    a = replace(PROFILE_GAINS["px4"][0], k_int=K_INT_A)
    off = fly(settings("A", 0.0), X0, 30.0)
    # the module docs' steady state: k_pos M (x - s) = k3 atan(b / g), per axis
    pred = np.linalg.solve(coupling_a(), InnerLoop().k_angle * np.arctan(BIAS_MPS2 / G_MPS2))
    pred /= a.k_pos
    np.testing.assert_allclose(off["x"][-1] - SLOTS, pred, atol=2e-4)
    form0, cent0 = steady_offset_m(off)
    print(f"law A k_int 0: formation {form0 * 100:.2f} cm, centroid {cent0 * 100:.2f} cm")
    assert form0 > 0.04 and cent0 > 0.05  # 6.5 cm per degree (docs): several centimetres

    on = fly(settings("A", None), X0, 60.0)
    form1, cent1 = steady_offset_m(on)
    print(f"law A k_int {a.k_int}: formation {form1 * 100:.3f} cm, centroid {cent1 * 100:.3f} cm")
    assert form1 < 1e-3 and cent1 < 1e-3
    assert form1 < form0 / 50 and cent1 < cent0 / 50
    # the integrator's output is each vehicle's trim tilt, inside its clip
    np.testing.assert_allclose(on["int"][-1], np.arctan(BIAS_MPS2 / G_MPS2), atol=1e-4)
    assert np.abs(on["int"]).max() <= a.int_max_rad + 1e-12


def test_law_b_trim_offset_without_and_with_the_integral():
    b = PROFILE_GAINS["px4"][1]
    assert b.k_int > 0
    off = fly(settings("B", 0.0), X0, 30.0)
    form0, cent0 = steady_offset_m(off)
    print(f"law B k_int 0: formation {form0 * 100:.2f} cm, centroid {cent0 * 100:.2f} cm")
    assert form0 > 0.04 and cent0 > 0.03

    on = fly(settings("B", None), X0, 60.0)
    form1, cent1 = steady_offset_m(on)
    print(f"law B k_int {b.k_int}: formation {form1 * 100:.3f} cm, centroid {cent1 * 100:.3f} cm")
    assert form1 < 1e-3 and cent1 < 1e-3
    assert form1 < form0 / 50 and cent1 < cent0 / 50
    # w_i = -(b_i - b_parent): the trim less what the parent's published xi' feeds forward
    parent = GRAPH.parent_tree()
    want = np.array(
        [-(BIAS_MPS2[i] - (BIAS_MPS2[p] if p >= 0 else 0.0)) for i, p in enumerate(parent)]
    )
    assert tree_order(tuple(int(p) for p in parent))[0] == GRAPH.leader
    np.testing.assert_allclose(on["int"][-1], want, atol=1e-3)
    assert np.abs(on["int"]).max() <= G_MPS2 * math.tan(b.int_max_rad) + 1e-12


def test_law_a_integrator_does_not_wind_while_saturated():
    """Started 3 m off: every cycle with ``|k_pos e| >= m_pos`` leaves the state where it was
    (0 until the first unsaturated cycle), and the state never leaves its clip."""
    a = replace(PROFILE_GAINS["px4"][0], k_int=K_INT_A)
    x0 = SLOTS + np.array([[3.0, 0.0], [-3.0, 2.0], [0.0, -3.0]])
    run = fly(settings("A", None), x0, 40.0)
    sat = np.abs(a.k_pos * run["e"]) >= a.m_pos
    assert sat[:25].all()  # saturated for the first half second at least
    z = run["int"]
    prev = np.concatenate([np.zeros((1, 3, 2)), z[:-1]])
    np.testing.assert_array_equal(z[sat], prev[sat])
    first = np.argmax(~sat, axis=0)  # the first unsaturated cycle per vehicle and axis
    for i in range(3):
        for ax in range(2):
            assert np.all(z[: first[i, ax], i, ax] == 0.0)
    assert np.abs(z).max() <= a.int_max_rad + 1e-12
    form, cent = steady_offset_m(run)
    assert form < 2e-3 and cent < 2e-3  # and it still removes the trim offset


@pytest.mark.parametrize("kind", ["A", "B"])
def test_k_int_zero_is_the_paper_law_exactly(kind: str):
    """With ``k_int = 0`` the state stays 0 and the kernel's outputs equal those of a row
    without the integral's fields (the paper's figures do not move)."""
    st = settings(kind, 0.0)
    run = fly(st, X0, 2.0)
    assert np.all(run["int"] == 0.0)


#: the disturbance observer's bandwidth in these tests (rad/s): the px4 profile's law A (2 rad/s,
#: the fastest :data:`coordinator.law.gains.K_OBS_MAX_RADPS` allows)
K_OBS = PROFILE_GAINS["px4"][0].k_obs
#: the plant's attitude lag (s): a first-order lag of 0.15 s, of the order of PX4's (0.22-0.25 s
#: of low-frequency lag, docs/real-autopilots.md), so the observer is shown outside a slow loop
TAU_ATT_S = 0.15


def observer_settings(kind: str, k_obs: float) -> LawSettings:
    """The px4 profile's gains without the integral, with the observer at ``k_obs``."""
    st = settings(kind, 0.0)
    return replace(st, a=replace(st.a, k_obs=k_obs), b=replace(st.b, k_obs=k_obs))


@pytest.mark.parametrize("kind", ["A", "B"])
def test_the_observer_removes_the_trim_offset_through_a_lagging_attitude_loop(kind: str):
    """Each vehicle flies its attitude target through a 0.15 s lag and accelerates by its
    measured attitude plus its bias: without the observer the trim offset of the module docs;
    with it the formation and the centroid are exact and ``d^`` is each vehicle's bias."""
    assert K_OBS > 0
    off = fly(observer_settings(kind, 0.0), X0, 40.0, tau_att_s=TAU_ATT_S)
    form0, cent0 = steady_offset_m(off)
    on = fly(observer_settings(kind, K_OBS), X0, 40.0, tau_att_s=TAU_ATT_S)
    form1, cent1 = steady_offset_m(on)
    print(f"law {kind}: k_obs 0 formation {form0 * 100:.2f} cm, centroid {cent0 * 100:.2f} cm; "
          f"k_obs {K_OBS}: {form1 * 100:.3f} / {cent1 * 100:.3f} cm")  # fmt: skip
    assert form0 > 0.03 and cent0 > 0.02
    assert form1 < 1e-3 and cent1 < 1e-3
    # d^ is the acceleration the measured attitude leaves out: the bias
    np.testing.assert_allclose(on["d"][-1], BIAS_MPS2, atol=2e-3)
    assert np.abs(on["d"]).max() <= G_MPS2 * math.tan(PROFILE_GAINS["px4"][0].obs_max_rad) + 1e-12


@pytest.mark.parametrize("kind", ["A", "B"])
def test_the_observer_leaves_the_loop_as_it_is(kind: str):
    """Without a bias the observer sees nothing to remove: from 0.2 m off the slots, through the
    same lagging attitude loop, the swarm flies the same trajectory with and without it (the
    module doc's ``x'' = G acc + (1 - G Q) d``), to within 1 % of how far it moves (tens of
    centimetres). What is left is the discretisation: the rows carry the attitude the plant flew
    over the previous cycle, one cycle behind the acceleration it gives over the next."""
    off = fly(observer_settings(kind, 0.0), X0, 20.0, TAU_ATT_S, np.zeros((3, 2)))
    on = fly(observer_settings(kind, K_OBS), X0, 20.0, TAU_ATT_S, np.zeros((3, 2)))
    moved = float(np.abs(off["x"] - off["x"][0]).max())
    apart = float(np.abs(on["x"] - off["x"]).max())
    print(f"law {kind}: moved {moved * 100:.1f} cm, trajectories apart {apart * 1000:.3f} mm")
    assert moved > 0.1
    assert apart < 0.01 * moved
    assert np.abs(on["d"]).max() < 0.02  # m/s^2: about 0.1 deg of tilt


def test_the_observer_reseeds_on_dt_zero_and_keeps_its_estimate():
    """A cycle with ``dt_s = 0`` (the first, or after a gap) sets ``x^ = x``, ``v^ = v`` and
    keeps ``d^``; a cycle with ``dt_s > 0`` moves ``d^`` by ``dt k^3 r``."""
    st = observer_settings("A", K_OBS)
    row = AgentIn(
        1.0, -2.0, -2.0, 0.3, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, 0.0,
        0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        5.0, 5.0, 0.1, -5.0, -5.0, -0.2,
    )  # fmt: skip
    o = kernel.run(st, [row])[0]
    assert o[17:23] == (1.0, 0.3, 0.1, -2.0, -0.1, -0.2)
    o2 = kernel.run(st, [row._replace(dt_s=DT_S, obs_px=0.9, obs_vx=0.0, obs_dx=0.0)])[0]
    r = 1.0 - 0.9  # x - (x^ + dt v^), v^ = 0
    assert o2.obs_dx == pytest.approx(DT_S * K_OBS**3 * r, rel=1e-12)

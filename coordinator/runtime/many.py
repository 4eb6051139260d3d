"""Many followers' control cycles in one numpy pass (a large flush of the agent group).

:meth:`coordinator.runtime.agent.Agent.step` is one agent's cycle on plain floats: about 10 us,
most of it the interpreter. A process hosting hundreds of agents steps tens of them in the same
loop iteration (their telemetry came in together, :mod:`coordinator.runtime.batch`), and there
the arithmetic is cheaper on arrays: :func:`step_followers` gathers the batch's own states and
their neighbours' published states once (Python, per agent and per edge), runs the law on
``(k,)`` arrays, and hands every agent its result through the same end of cycle as the scalar
step (``Agent._finish``: attitude target out, loop figures, state and setpoint published).

The maths, for the k followers ``i`` of the batch (paper axes: x north, y east, z up; the slots
``s`` of the plan at ``now``; ``F_i`` the in-neighbours whose published state is fresh, i.e. at
most ``STALE_S`` old, exactly the ones the scalar step uses):

* law A (eqs. 13-24 with formup's sign, :func:`coordinator.law.laws.law_a_agent`):
  ``e_i = sum_{j in F_i} ((x_i - s_i) - (x_j - s_j)) = |F_i| (x_i - s_i) - sum_{j in F_i} (x_j -
  s_j)``, the sum over edges by ``numpy.bincount``; ``p = sat(k_vel v, m_vel) + sat(k_pos e,
  m_pos)``; ``acc = -g tan(sat(p / k_angle, tilt_max))``; ``xi = v + kappa (x - s)`` published;
* law B (eqs. 29-44, :func:`coordinator.law.laws.law_b_agent`): ``xi_i = v_i + kappa (x_i -
  s_i)``, ``n_i = |F_i| xi_i - sum_{j in F_i} xi_j``, ``u~_i`` the parent's published ``xi_dot``
  (0 when stale), ``acc = clip_norm(-gamma n_i + u~_i - kappa v_i, g tan(tilt_max))``,
  ``xi_dot_i = acc + kappa v_i``;
* the outer loop: :func:`coordinator.law.outer.attitude_target` (roll, pitch at the measured
  heading, eq. (3) thrust, quaternion at the held heading).

The leader is never in a batch (its centroid term reads every vehicle: the scalar step runs it).
The sums regroup the scalar step's additions (``|F_i| dx - sum`` instead of ``sum (dx - .)``),
so the two agree to rounding (the tests hold them to 1e-12). Below ``VECTOR_MIN`` agents the
array overhead (~60 us a batch) costs more than it saves and the group steps them one by one.
Measured per agent (1000-vehicle cycle, publishing included): 15 us scalar; on arrays 20 us in
batches of 12, 12.5 in batches of 50, 11.5 in batches of 200. The gather and the end of cycle
stay per agent in Python: the arrays remove the arithmetic, not the interpreter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from coordinator.law.outer import attitude_target
from coordinator.runtime.batch import derived

if TYPE_CHECKING:
    from coordinator.runtime.agent import Agent

__all__ = ["VECTOR_MIN", "step_followers"]

#: the smallest batch stepped on arrays (fewer: one scalar step each)
VECTOR_MIN = 32


def step_followers(
    agents: Sequence[Agent], now_s: float, defer: list[tuple[Any, ...]] | None = None
) -> list[bool | BaseException]:
    """One cycle of every agent in ``agents`` (followers of one plan over one store) at clock time
    ``now_s``; per agent: True (ran), False (no usable state, as :meth:`Agent.step`) or the
    exception its end of cycle raised (its link failed: the others still ran). ``defer``: as
    :meth:`Agent.step` (the publications queued, not made)."""
    from coordinator.runtime.agent import STALE_S  # the agent module imports this one lazily

    out: list[bool | BaseException] = [False] * len(agents)
    if not agents:
        return out
    plan = agents[0].plan
    for ag in agents:
        if ag._version != plan.version:
            ag._derive()
    st = plan.settings
    slots = derived(plan).slots_m(now_s)
    rows: list[tuple[float, ...]] = []
    live: list[tuple[int, Agent, object]] = []
    for r, ag in enumerate(agents):
        s = ag.io.state()
        if not (s.has_position and s.has_attitude):  # type: ignore[attr-defined]
            ag.stats.skipped_no_state += 1
            continue
        rows.append((*s.pos_ned_m, *s.vel_ned_mps, *s.euler_rad))  # type: ignore[attr-defined]
        live.append((r, ag, s))
    if not live:
        return out
    x = np.array(rows, dtype=float)
    finite = np.isfinite(x[:, :6]).all(axis=1)
    if not finite.all():  # a non-finite position or velocity: no cycle, as Agent.step
        for r in np.flatnonzero(~finite).tolist():
            live[r][1].stats.skipped_no_state += 1
        keep = finite.tolist()
        live = [e for e, ok in zip(live, keep, strict=True) if ok]
        rows = [e for e, ok in zip(rows, keep, strict=True) if ok]
        if not live:
            return out
        x = x[finite]
    k = len(live)
    get = agents[0].states.get
    law_a = st.kind == "A"
    owner: list[int] = []  # batch row of each fresh edge
    src: list[int] = []  # its neighbour's vehicle index
    vals: list[tuple[float, float]] = []  # the neighbour's published (x, y) (A) or xi (B)
    count = np.zeros(k)
    parent_u = np.zeros((k, 2))
    for r, (_, ag, _) in enumerate(live):
        n_fresh = 0
        for j, vid in ag._nbr_ids:
            entry = get(vid)
            if entry is not None and now_s - entry.received_s <= STALE_S:
                m = entry.value
                v = m.pos_ned_m if law_a else m.xi
                owner.append(r)
                src.append(j)
                vals.append((v[0], v[1]))
                n_fresh += 1
        count[r] = n_fresh
        if n_fresh < len(ag._nbr_ids):
            ag.stats.stale_neighbour += 1
        if not law_a:
            pm = ag._fresh(ag.parent, now_s)
            if pm is not None:
                parent_u[r] = pm.xi_dot[:2]
    idx = np.array([ag.index for _, ag, _ in live])
    pos, vel = x[:, 0:2], x[:, 3:5]  # paper x, y = NED north, east
    z_up, vz_up = -x[:, 2], -x[:, 5]
    d = pos - slots[idx]
    g = st.g_mps2
    kappa = st.b.kappa
    sums = np.zeros((k, 2))
    if owner:
        o = np.asarray(owner)
        v = np.asarray(vals)
        if law_a:
            v = v - slots[np.asarray(src)]  # x_j - s_j
        sums[:, 0] = np.bincount(o, weights=v[:, 0], minlength=k)
        sums[:, 1] = np.bincount(o, weights=v[:, 1], minlength=k)
    xi = vel + kappa * d
    if law_a:
        a, inner = st.a, st.inner
        e = count[:, None] * d - sums
        p = np.clip(a.k_vel * vel, -a.m_vel, a.m_vel) + np.clip(a.k_pos * e, -a.m_pos, a.m_pos)
        acc = -g * np.tan(np.clip(p / inner.k_angle, -inner.tilt_max_rad, inner.tilt_max_rad))
        xi_dot = np.zeros((k, 2))
        cons = e
    else:
        b = st.b
        nsum = count[:, None] * xi - sums
        bar = -b.gamma * nsum + parent_u - kappa * vel
        lim = g * math.tan(st.inner.tilt_max_rad)
        norm = np.sqrt(bar[:, 0] * bar[:, 0] + bar[:, 1] * bar[:, 1])
        acc = bar * np.minimum(1.0, lim / np.maximum(norm, 1e-300))[:, None]
        xi_dot = acc + kappa * vel
        cons = np.zeros((k, 2))
    yaw_m = x[:, 8]
    for r, (_, ag, _) in enumerate(live):
        if ag.yaw_hold_rad is None:
            ag.yaw_hold_rad = float(yaw_m[r])
    hold = np.array([ag.yaw_hold_rad for _, ag, _ in live])
    tgt = attitude_target(
        acc, yaw_m, z_up, vz_up, st.altitude_m, x[:, 6], x[:, 7], st.outer, g, yaw_d_rad=hold
    )
    # back to per-agent tuples of Python floats, built in C (zip over columns)
    q_t = list(zip(*tgt.q_wxyz.T.tolist(), strict=True))
    th_l = tgt.thrust_norm.tolist()
    xi_t, xd_t, cons_t, acc_t = (
        list(zip(*a2.T.tolist(), strict=True)) for a2 in (xi, xi_dot, cons, acc)
    )
    zero = (0.0, 0.0)
    for r, (i, ag, s) in enumerate(live):
        row = rows[r]
        try:
            ag._finish(
                row[0:3], row[3:6], row[6:9], getattr(s, "armed", False),  # type: ignore[arg-type]
                s.t_position_s, s.t_attitude_s,  # type: ignore[attr-defined]
                xi_t[r], xd_t[r], q_t[r], th_l[r], cons_t[r], acc_t[r], zero,  # type: ignore[arg-type]
                defer,
            )  # fmt: skip
            out[i] = True
        except Exception as exc:  # this agent's link failed; the others go on
            out[i] = exc
    return out

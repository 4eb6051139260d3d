r"""The control kernel: one control cycle of k agents, from their gathered inputs to their
attitude targets, law A or law B with the leader's centroid input, the outer loop and the
quaternion.

The runtime's agents (:mod:`coordinator.runtime.agent`) gather what a cycle reads into one
:class:`AgentIn` row per agent (their own MAVLink state, sums over their neighbours' published
states, the leader's centroid sums and reference) and call :func:`run` once for every batch a
wake-up steps (k = 1 included); it returns one :class:`AgentOut` per row, which each agent
scatters (attitude target to its vehicle, its state and law terms to the bus). The whole-swarm
laws (:class:`coordinator.law.law_a.LawA`/``law_b.LawB``, the offline runner's) and the outer loop's
array functions (:mod:`coordinator.law.outer`) evaluate the same terms (without the integral
action and the observer, whose states only the agents carry).

One cycle (:func:`cycle`), per agent i, in the paper's axes (x north, y east, z up: NED with down
flipped, :mod:`coordinator.law.frames`), ``d = x_i - s_i`` (``s`` the plan's slots), ``n`` the
neighbours whose published state is fresh and ``sum_j`` over them:

* law A: ``e = n d - sum_j (x_j - s_j)``; the leader subtracts
  ``u_1 = k_cm sat(x_cm^d - x_cm, m_cm) / w_l`` with ``x_cm = w_l x_l + sum_{k != l} w_k x_k``
  over every other vehicle's published position (:func:`leader_centroid`);
  ``p = sat(k_vel v, m_vel) + sat(k_pos e, m_pos)``, ``acc = -g tan(sat(p / k3, tilt_max))``;
  ``xi = v + kappa d`` is published, ``xi' = 0``;
* law B: ``xi = v + kappa d``, ``acc = clip_norm(-gamma (n xi - sum_j xi_j) + u~ - kappa v,
  g tan(tilt_max))``, ``xi' = acc + kappa v``; ``u~`` is the parent's published ``xi'`` (0 when
  stale), or for the leader ``u~_l = -k_cm sat(xi_cm - xi_cm^d, m_cm) + xi_cm^d'`` with
  ``xi_cm = w_l xi_l + sum_{k != l} w_k xi_k``;
* the integral action (``k_int > 0``; :mod:`coordinator.law.terms`): law A adds the agent's tilt
  ``z`` to ``p / k3`` and steps ``z' = k_int k_pos e / k3``; law B adds its acceleration ``w`` to
  ``-gamma (n xi - sum_j xi_j)`` (inside the norm clip, so ``xi'`` includes it) and steps
  ``w' = k_int f``; both over ``dt_s``, gated by the saturations, clipped; the state goes out in
  :class:`AgentOut` and the runtime hands it back in the next cycle's :class:`AgentIn`;
* the disturbance observer (``k_obs > 0`` of the flown law; :func:`coordinator.law.terms.observe`):
  from the own position and the acceleration the measured attitude gives, its estimate ``d^``
  of what that attitude leaves out; the attitude target flies ``acc - d^`` (``acc``, ``xi'``
  and the published terms stay the law's);
* the outer loop (:mod:`coordinator.law.outer`): roll and pitch targets for ``acc`` (``acc - d^``
  with the observer) at the measured heading, eq. (3)'s normalised thrust on the measured
  altitude and tilt, and the ZYX quaternion of (roll_d, pitch_d, held heading).

A leader's row without a reference, or with some vehicle's state missing or stale, has
``lead = 0``: no centroid input (law A: no pull; law B: ``u~_l = 0``). The terms are those of
:mod:`coordinator.law.terms` (derivations: :mod:`coordinator.law.law_a`,
:mod:`coordinator.law.law_b`).

:func:`run` evaluates a batch below :data:`VECTOR_MIN` rows row by row on Python floats (numpy's
fixed cost per call exceeds one agent's arithmetic) and a larger one once on ``(k,)`` columns;
both evaluate :func:`cycle`, the same expressions (:mod:`coordinator.law.ops`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from coordinator.law import gains
from coordinator.law.frames import quat_wxyz
from coordinator.law.ops import ARRAYS, FLOATS, Ops
from coordinator.law.outer import OuterGains, accel_xy, thrust_of, tilt_xy
from coordinator.law.terms import (
    centroid,
    consensus,
    law_a_acc,
    law_a_int,
    law_a_p,
    law_a_q,
    law_b_clip,
    law_b_command,
    law_b_int,
    law_b_terms,
    leader_feedback_b,
    leader_pull_a,
    observe,
    xi,
)

__all__ = [
    "VECTOR_MIN",
    "AgentIn",
    "AgentOut",
    "LawSettings",
    "cycle",
    "leader_centroid",
    "run",
]

#: the smallest batch evaluated on arrays (fewer rows: one float evaluation each)
VECTOR_MIN = 32


@dataclass(frozen=True)
class LawSettings:
    """Which law flies and its numbers (the same for every agent of a swarm)."""

    kind: str  # "A" or "B"
    a: gains.LawAGains
    b: gains.LawBGains
    inner: gains.InnerLoop
    outer: OuterGains
    altitude_m: float
    g_mps2: float = 9.81


class AgentIn(NamedTuple):
    """One agent's inputs to a cycle (floats; the columns of a batch: ``(k,)`` arrays).

    Own state (MAVLink NED, rad): ``pn, pe, pd``, ``vn, ve, vd``, ``roll, pitch, yaw``; the held
    heading ``yaw_hold``; the own slot ``sx, sy`` (paper axes). Neighbours: ``n_nb`` fresh ones,
    ``nb_x, nb_y`` the sums of their published horizontal positions (law A; NED north, east) or
    ``xi`` (law B), ``nb_sx, nb_sy`` the sums of their slots (law A). Leader: ``lead`` 1 when
    the centroid input applies (else 0), ``w_lead`` its centroid weight (1 when not ``lead``),
    ``cx, cy`` the centroid ``x_cm`` (A) or ``xi_cm`` (B) of :func:`leader_centroid` (0 when not
    ``lead``), and the reference sample ``ref_*`` (pos m, vel m/s, acc m/s^2). Law B follower:
    ``up_x, up_y`` its parent's published ``xi'`` (0 when stale). The integral action: ``dt_s``
    the time since the agent's previous cycle (s; 0: do not integrate) and ``int_x, int_y`` its
    state after that cycle (law A: tilt, rad; law B: acceleration, m/s^2; 0 with ``k_int = 0``).
    The disturbance observer: ``obs_p*, obs_v*, obs_d*`` its estimates after that cycle per paper
    axis (m, m/s, m/s^2), re-seeded by ``dt_s = 0``; with ``k_obs = 0`` the cycle returns the
    measured position and velocity and keeps ``obs_d*``.
    """

    pn: Any
    pe: Any
    pd: Any
    vn: Any
    ve: Any
    vd: Any
    roll: Any
    pitch: Any
    yaw: Any
    yaw_hold: Any
    sx: Any
    sy: Any
    n_nb: Any
    nb_x: Any
    nb_y: Any
    nb_sx: Any
    nb_sy: Any
    lead: Any
    w_lead: Any
    cx: Any
    cy: Any
    ref_px: Any
    ref_py: Any
    ref_vx: Any
    ref_vy: Any
    ref_ax: Any
    ref_ay: Any
    up_x: Any
    up_y: Any
    dt_s: Any = 0.0
    int_x: Any = 0.0
    int_y: Any = 0.0
    obs_px: Any = 0.0
    obs_vx: Any = 0.0
    obs_dx: Any = 0.0
    obs_py: Any = 0.0
    obs_vy: Any = 0.0
    obs_dy: Any = 0.0


class AgentOut(NamedTuple):
    """One agent's cycle result (paper axes): ``acc_*`` the horizontal acceleration command
    (m/s^2), ``xi_*``, ``xi_dot_*`` to publish, ``e_*`` law A's consensus error (m; 0 for law
    B), ``u_*`` the leader's centroid input (law A: ``u_1`` in m; law B: ``u~_l`` in m/s^2; 0
    for the others), ``q_w .. q_z`` the attitude target (FRD -> NED), ``thrust`` (1 = hover) and
    ``int_x, int_y`` the integral action's state after this cycle (the next cycle's ``int_*``),
    ``obs_*`` the disturbance observer's (the next cycle's ``obs_*``). ``acc_*`` is the law's
    command; with ``k_obs > 0`` the attitude target flies ``acc - obs_d``.
    """

    acc_x: Any
    acc_y: Any
    xi_x: Any
    xi_y: Any
    xi_dot_x: Any
    xi_dot_y: Any
    e_x: Any
    e_y: Any
    u_x: Any
    u_y: Any
    q_w: Any
    q_x: Any
    q_y: Any
    q_z: Any
    thrust: Any
    int_x: Any
    int_y: Any
    obs_px: Any
    obs_vx: Any
    obs_dx: Any
    obs_py: Any
    obs_vy: Any
    obs_dy: Any


def cycle(o: Ops, st: LawSettings, r: AgentIn) -> AgentOut:
    """One cycle of the agents of ``r`` (module docstring), on floats or arrays (by ``o``).

    On floats a row without ``lead`` skips the leader's terms (they are 0 there); on arrays every
    row evaluates them and ``lead`` zeroes them.
    """
    (
        pn, pe, pd, vn, ve, vd, roll, pitch, yaw, yaw_hold, sx, sy, n_nb, nb_x, nb_y, nb_sx,
        nb_sy, lead, w, cx, cy, ref_px, ref_py, ref_vx, ref_vy, ref_ax, ref_ay, up_x, up_y, dt,
        ix, iy, opx, ovx, odx, opy, ovy, ody,
    ) = r  # fmt: skip
    g, kappa = st.g_mps2, st.b.kappa
    dx, dy = pn - sx, pe - sy
    xix, xiy = xi(vn, pn, sx, kappa), xi(ve, pe, sy, kappa)
    leads = o is ARRAYS or lead
    ux = uy = 0.0
    if st.kind == "A":
        a, inner = st.a, st.inner
        ex = consensus(n_nb, dx, nb_x - nb_sx)
        ey = consensus(n_nb, dy, nb_y - nb_sy)
        if leads:
            ux = lead * leader_pull_a(o, ref_px, cx, a, w)
            uy = lead * leader_pull_a(o, ref_py, cy, a, w)
            ex, ey = ex - ux, ey - uy
        px, py = law_a_p(o, ex, vn, a), law_a_p(o, ey, ve, a)
        ax = law_a_acc(o, law_a_q(o, px, inner, ix), g)
        ay = law_a_acc(o, law_a_q(o, py, inner, iy), g)
        if a.k_int > 0.0:
            ix = law_a_int(o, ix, ex, px, a, inner, dt)
            iy = law_a_int(o, iy, ey, py, a, inner, dt)
        xdx = xdy = 0.0
    else:
        b = st.b
        cbx, kvx = law_b_terms(consensus(n_nb, xix, nb_x), vn, b)
        cby, kvy = law_b_terms(consensus(n_nb, xiy, nb_y), ve, b)
        fbx = fby = 0.0
        if leads:
            fbx = lead * leader_feedback_b(o, cx, ref_px, ref_vx, b)
            fby = lead * leader_feedback_b(o, cy, ref_py, ref_vy, b)
            ux = fbx + lead * (ref_ax + kappa * ref_vx)
            uy = fby + lead * (ref_ay + kappa * ref_vy)
        lim = g * math.tan(st.inner.tilt_max_rad)
        prex, prey = law_b_command(cbx + ix, cby + iy, ux + up_x, uy + up_y, kvx, kvy)
        ax, ay, xdx, xdy = law_b_clip(o, prex, prey, kvx, kvy, lim)
        if b.k_int > 0.0:
            # gate: the command inside its norm clip and (leader) xi_cm - xi_cm^d inside m_cm
            gate = o.inside(o.sqrt(prex * prex + prey * prey), lim)
            if leads:
                xd_x, xd_y = ref_vx + kappa * ref_px, ref_vy + kappa * ref_py
                out_x = 1.0 - o.inside(cx - xd_x, b.m_cm)
                out_y = 1.0 - o.inside(cy - xd_y, b.m_cm)
                gate = gate * (1.0 - lead * o.hi(out_x, out_y))
            ix, iy = law_b_int(o, ix, iy, cbx + fbx, cby + fby, gate, b, dt, g)
        ex = ey = 0.0
    obs = st.a if st.kind == "A" else st.b
    if obs.k_obs > 0.0:
        amx, amy = accel_xy(o, roll, pitch, yaw, g)
        d_max = g * math.tan(obs.obs_max_rad)
        opx, ovx, odx = observe(o, opx, ovx, odx, pn, vn, amx, dt, obs.k_obs, d_max)
        opy, ovy, ody = observe(o, opy, ovy, ody, pe, ve, amy, dt, obs.k_obs, d_max)
        fly_x, fly_y = ax - odx, ay - ody
    else:  # off: its position and velocity follow the measured ones, so turning it on (a law
        # step to a law with k_obs > 0) starts from them; d^ is kept
        opx, ovx, opy, ovy = pn, vn, pe, ve
        fly_x, fly_y = ax, ay
    roll_d, pitch_d = tilt_xy(o, fly_x, fly_y, yaw, st.outer.tilt_max_rad, g)
    thrust = thrust_of(o, -pd, -vd, st.altitude_m, roll, pitch, st.outer, g)
    qw, qx, qy, qz = quat_wxyz(o, roll_d, pitch_d, yaw_hold)
    return AgentOut(
        ax, ay, xix, xiy, xdx, xdy, ex, ey, ux, uy, qw, qx, qy, qz, thrust, ix, iy,
        opx, ovx, odx, opy, ovy, ody,
    )  # fmt: skip


def run(st: LawSettings, rows: Sequence[AgentIn]) -> list[AgentOut]:
    """One cycle of every agent of ``rows`` (floats), its :class:`AgentOut` (floats) each."""
    if len(rows) < VECTOR_MIN:
        return [cycle(FLOATS, st, r) for r in rows]
    cols = np.array(rows, dtype=float).T
    out = cycle(ARRAYS, st, AgentIn._make(cols))
    flat = np.array(np.broadcast_arrays(*out)).T.tolist()
    return [AgentOut._make(f) for f in flat]


def leader_centroid(
    st: LawSettings,
    pn: float,
    pe: float,
    vn: float,
    ve: float,
    sx: float,
    sy: float,
    w_own: float,
    weights: Sequence[float],
    vectors: Sequence[Sequence[float]],
) -> tuple[float, float]:
    """The leader's ``(cx, cy)`` on Python floats: ``x_cm = w_l x_l + sum_{k != l} w_k x_k``
    (law A; ``vectors`` the others' published positions) or ``xi_cm`` likewise with its own
    ``xi = v + kappa (x - s)`` (law B; ``vectors`` the others' published ``xi``)."""
    if st.kind == "A":
        own = (pn, pe)
    else:
        kappa = st.b.kappa
        own = (xi(vn, pn, sx, kappa), xi(ve, pe, sy, kappa))
    return centroid(w_own, own, weights, vectors)

r"""Stability margins of the formation laws on a real (lagging) attitude loop: condition (8) ext.

The inner-loop models
=====================
The coordinator sends a tilt target ``theta_d`` and the autopilot realises a tilt ``theta``. Every
autopilot profile's closed attitude loop is modelled per roll/pitch axis as a transport delay and a
second-order lag::

    theta(s) / theta_d(s) = G(s) = wn^2 exp(-s tau) / (s^2 + 2 zeta wn s + wn^2)

(:class:`InnerLoopModel`). ``tau`` is everything between the coordinator's command and the
autopilot's response that is not the lag: the wire both ways, the autopilot's setpoint handling and
its estimator. ``paper`` is the paper's ideal inner loop (eq. 12's k3 = 64, k4 = 16 unsaturated:
``wn = 8``, ``zeta = 1``, no delay). ``px4`` was fitted on PX4 SITL over the wire (OFFBOARD
attitude, SET_ATTITUDE_TARGET at 50 Hz; ``tests/data/README.md``): roll and pitch ``wn`` 9.5 rad/s,
``zeta`` 0.90, ``tau`` 56 ms in PX4's time (58 ms in wall time at a real-time factor of 0.985);
yaw ``wn`` 3.0 rad/s, ``zeta`` 0.40, 0.12 s; thrust 20 ms then a 50 ms first-order lag (the SIH
motor constant). The low-frequency lag of G is ``tau + 2 zeta / wn``: 0.25 s for px4, the
"0.22 s late" seen on the wire. ``ardupilot`` was fitted the same way on ArduCopter SITL
(GUIDED_NOGPS, raw thrust, ``tests/data/ardupilot_sitl_attitude.npz``): roll and pitch 20 ms +
``wn`` 28 rad/s, ``zeta`` 2.2, an overdamped pair (poles -6.8 and -117 /s: ArduPilot's input
shaping, ATC_INPUT_TC 0.15 s, and its fast rate loop), lag 0.18 s; yaw 0.22 s + 4.0 rad/s,
``zeta`` 0.60; thrust a 20 ms lag. Its lag is shorter than the paper's loop's, so every profile's
gains keep (and widen) their margins on it (paper gains on the triangle: law A damping 0.72,
56 deg; law B 0.72, 52 deg).

Linearised outer chain
======================
Each horizontal axis of vehicle i is a double integrator driven by the realised tilt,
``x_i'' = g theta_i`` (sign folded in). Both laws command, per axis, a linear combination of
velocity and position over the graph; diagonalising the graph's coupling matrix ``M`` (eigenvalue
``mu``, complex for directed graphs) splits the swarm into independent modes, each

    s^2 X = -G(s) (k_v s + k_p) X,          L(s) = G(s) (k_v s + k_p) / s^2       (loop gain)

* law A (eqs. 23-28, see :mod:`coordinator.law.law_a`): ``acc = -(g/k3)(k_vel v + k_pos e)`` with
  ``e = M x``, ``M = L + (k_cm / w_l) e_l w^T`` (the Laplacian plus the leader's centroid pull),
  so ``k_v = g k_vel / k3``, ``k_p = g k_pos mu / k3``;
* law B (eqs. 29-33): ``xi' = -A xi`` with ``A = (I - B)^{-1} (gamma L + k_cm e_l w^T)`` and
  ``u = xi' - kappa v``, ``xi = v + kappa x``, so ``k_v = mu + kappa``, ``k_p = mu kappa``.

With ``G = 1`` (an ideal inner loop) each mode is ``s^2 + k_v s + k_p``, stable for ``k_v > 0``,
``k_p > 0`` and critically damped or better when ``k_v^2 >= 4 k_p``; the paper's condition (8)
``k_v^2 >= 2 k_p`` (damping ratio ``>= 0.707``) is the same statement for its saturated pairs.
With a lag the characteristic equation of a mode is

    s^2 (s^2 + 2 zeta wn s + wn^2) P_d(s) + wn^2 P_n(s) (k_v s + k_p) = 0,

``P_n / P_d`` the (3, 3) Pade approximant of ``exp(-s tau)``. Its roots are the mode's
closed-loop poles; the *damping ratio* of the loop is the smallest ``-Re(p) / |p|`` over them
(negative: unstable). The *phase margin* is ``180 deg + arg L(j w_c)`` at each crossover
``|L(j w_c)| = 1`` (both signs of ``w`` for complex ``mu``), the smallest; the *delay margin*
``PM / w_c`` is how much more delay the loop takes before it oscillates. The extended condition is

    every mode stable, damping ratio >= min(DAMPING_MIN, zeta_0 / 2), phase margin >= PM_MIN_DEG

(``zeta_0`` the mode's damping with an ideal inner loop: the lag may cost at most half of it; a
long directed cycle's slow modes are lightly damped whatever the inner loop)

for the swarm's graph and its autopilot's inner loop (:func:`check_margins`). Large tilts saturate
the laws (``sat`` in eqs. 23-28); the linear margins hold the small-signal loop that forms and
holds the formation.

The integral action (``k_int``)
===============================
Both laws' optional integral (:mod:`coordinator.law.terms`) integrates each vehicle's own
feedback, so per mode it multiplies the position part by ``(1 + k_int / s)``:

* law A: ``acc = -(g/k3)(k_vel v + k_pos (1 + k_int / s) e)``: ``k_p -> k_p + k_i / s`` with
  ``k_i = k_int k_p``;
* law B: ``xi' = -(1 + k_int / s) A (xi - xi^d)``, ``u = xi' - kappa v``: per mode
  ``s^2 X = -G [(mu + kappa) s + mu (kappa + k_int) + mu kappa k_int / s] X``.

The loop gain becomes ``L(s) = G(s) (k_v s^2 + k_p s + k_i) / s^3`` and the characteristic
equation ``s^3 (s^2 + 2 zeta wn s + wn^2) P_d + wn^2 P_n (k_v s^2 + k_p s + k_i) = 0``
(:func:`mode_poles` with ``k_i``). The integral adds a pole near ``-k_int`` (the rate at which a
trim offset is removed: the slowest pole, ``Margins.decay_per_s``) and a zero at ``-k_int`` in
law A (law B: the zeros of ``(mu + kappa) s^2 + mu (kappa + k_int) s + mu kappa k_int``); its
price is phase lag ``atan(k_int / w)`` at every frequency, most near the crossover, so damping
and phase margin fall as ``k_int`` approaches the slow modes' crossover. The same extended
condition holds it, with the damping requirement taken from the mode's ideal damping *without*
the integral (the integral may not lower its own bar). On the triangle with the px4 profile's
proportional gains and PX4's fitted loop: law A k_int 0.3 damping 0.32 (0.42 without), phase
margin 28 deg (29), slowest pole 0.36 /s; 0.4 fails (0.22); law B k_int 0.4 damping 0.31
(0.32), 25 deg (29), delay margin 133 ms (150), slowest pole 0.70 /s; up to 0.7 passes.
A long directed cycle's slow modes (``|mu| << 1``) cannot take a zero above their crossover:
300 vehicles on a directed cycle are unstable with law A's k_int 0.3 (the swarm file then flies
without the profile's integral, :mod:`coordinator.swarmfile`).

What the margins say about PX4: its loop's lag (0.25 s) is the paper's ideal loop's (k3 = 64,
k4 = 16: ``2 zeta / wn`` = 0.25 s) plus 56 ms, so the paper's gains keep their margins on it (law
A on the triangle: damping 0.66, 49 deg; law B: 0.56, 42 deg). The lag does not explain the
formation that never forms on PX4 SITL. What does (measured, tests/data/README.md): PX4's EKF
horizontal velocity disagrees with the derivative of its own position by 0.1-0.5 m/s over seconds,
and each mode turns a velocity bias ``b`` into a position offset ``k_v b / k_p`` (the *bias gain*:
law A ``k_vel / (k_pos mu)``, 3.3 s at the paper's gains for the centroid mode; law B
``1/kappa + 1/mu``, 2 s). The stiffest position loops the margins allow lower it
(:data:`coordinator.law.gains.PROFILE_GAINS`), which pays off once the law damps on a velocity
consistent with the position (a filtered derivative of LOCAL_POSITION_NED: law B then held the
triangle at 15 cm RMS on PX4 SITL, below PX4's own position hold, 24 cm).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coordinator.errors import GainError

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

G_MPS2 = 9.81
DAMPING_MIN = 0.25
PM_MIN_DEG = 20.0


@dataclass(frozen=True)
class InnerLoopModel:
    """An autopilot's closed attitude/thrust loop (see the module doc), SI units.

    Roll/pitch: ``wn_radps``, ``zeta``, ``delay_s``; yaw: ``yaw_wn_radps``, ``yaw_zeta`` (same
    delay plus ``yaw_delay_s``); thrust: ``thrust_delay_s`` then a first-order lag
    ``thrust_lag_s``.
    """

    name: str
    wn_radps: float
    zeta: float
    delay_s: float
    yaw_wn_radps: float
    yaw_zeta: float
    yaw_delay_s: float = 0.0
    thrust_delay_s: float = 0.0
    thrust_lag_s: float = 0.0

    @property
    def lag_s(self) -> float:
        """Low-frequency lag ``tau + 2 zeta / wn`` of the roll/pitch response (s)."""
        return self.delay_s + 2.0 * self.zeta / self.wn_radps

    def describe(self) -> str:
        return (
            f"{self.name} inner loop ({self.delay_s * 1e3:.0f} ms + wn {self.wn_radps:g} rad/s, "
            f"zeta {self.zeta:g})"
        )


INNER_LOOPS: dict[str, InnerLoopModel] = {
    "paper": InnerLoopModel("paper", 8.0, 1.0, 0.0, 4.0, 1.0),
    "px4": InnerLoopModel(
        "px4",
        9.5,
        0.90,
        0.056,
        3.0,
        0.40,
        yaw_delay_s=0.064,
        thrust_delay_s=0.02,
        thrust_lag_s=0.05,
    ),
    "ardupilot": InnerLoopModel(
        "ardupilot",
        28.0,
        2.2,
        0.020,
        4.0,
        0.60,
        yaw_delay_s=0.198,
        thrust_delay_s=0.0,
        thrust_lag_s=0.02,
    ),
}


def inner_loop_model(autopilot: str) -> InnerLoopModel:
    """The model of an autopilot profile (``px4``, ``ardupilot``, ``paper``; ``auto`` -> px4)."""
    return INNER_LOOPS["px4" if autopilot == "auto" else autopilot]


@dataclass(frozen=True)
class Margins:
    """The worst mode's figures: damping ratio, phase margin (deg), crossover (rad/s), its
    delay margin (s), the mode's eigenvalue and its slowest pole's decay rate (1/s)."""

    damping: float
    phase_margin_deg: float
    crossover_radps: float
    delay_margin_s: float
    mode: complex
    decay_per_s: float
    damping_ideal: float = 1.0
    """The same mode's damping ratio with an ideal inner loop (``G = 1``) and no integral action:
    what the graph and the proportional gains give before any lag (a long directed cycle's slow
    modes are lightly damped by nature)."""

    @property
    def damping_required(self) -> float:
        """``min(DAMPING_MIN, damping_ideal / 2)``: the lag may cost at most half the damping."""
        return min(DAMPING_MIN, 0.5 * self.damping_ideal)

    @property
    def score(self) -> float:
        """``min(damping / required, phase margin / PM_MIN_DEG)``: >= 1 meets the condition."""
        return min(self.damping / self.damping_required, self.phase_margin_deg / PM_MIN_DEG)

    @property
    def stable(self) -> bool:
        return self.damping > 0.0

    def describe(self) -> str:
        if not self.stable:
            return f"unstable (damping ratio {self.damping:.2f}, mode {self.mode:.3g})"
        return (
            f"damping ratio {self.damping:.2f}, phase margin {self.phase_margin_deg:.0f} deg "
            f"at {self.crossover_radps:.2f} rad/s (delay margin {self.delay_margin_s * 1e3:.0f} ms)"
        )


def _pade3(tau: float) -> tuple[FloatArray, FloatArray]:
    """Numerator, denominator (highest power first) of the (3, 3) Pade approximant of e^{-s tau}."""
    c = np.array([tau**3 / 120.0, tau**2 / 10.0, tau / 2.0, 1.0])
    return c * np.array([-1.0, 1.0, -1.0, 1.0]), c


def _numerator(k_v: complex, k_p: complex, k_i: complex) -> tuple[ComplexArray, int]:
    """The loop's numerator ``N(s)`` (highest power first) over ``s^order``: ``k_v s + k_p`` over
    ``s^2`` without an integral (``k_i = 0``), else ``k_v s^2 + k_p s + k_i`` over ``s^3``."""
    if k_i == 0:
        return np.array([k_v, k_p], dtype=complex), 2
    return np.array([k_v, k_p, k_i], dtype=complex), 3


def mode_poles(
    k_v: complex, k_p: complex, model: InnerLoopModel, k_i: complex = 0.0
) -> ComplexArray:
    """Closed-loop poles of one mode ``s^2 X = -G(s) (k_v s + k_p + k_i / s) X`` (module doc)."""
    wn, z = model.wn_radps, model.zeta
    pn, pd = _pade3(model.delay_s)
    num, order = _numerator(k_v, k_p, k_i)
    lhs = np.polymul(np.polymul([1.0] + [0.0] * order, [1.0, 2 * z * wn, wn * wn]), pd)
    rhs = np.polymul(wn * wn * pn.astype(complex), num)
    # complex coefficients: np.roots is already complex128 (asarray returns it, no copy)
    return np.asarray(np.roots(np.polyadd(lhs.astype(complex), rhs)), dtype=np.complex128)


def loop_gain(
    w_radps: ArrayLike, k_v: complex, k_p: complex, model: InnerLoopModel, k_i: complex = 0.0
) -> ComplexArray:
    """``L(j w)`` of one mode (exact delay)."""
    s = 1j * np.asarray(w_radps, dtype=float)
    wn, z = model.wn_radps, model.zeta
    g = wn * wn * np.exp(-s * model.delay_s) / (s * s + 2 * z * wn * s + wn * wn)
    return g * (k_v * s + k_p + k_i / s) / (s * s)


_W = np.concatenate([-np.logspace(2.5, -3, 3000), np.logspace(-3, 2.5, 3000)])


def mode_margins(
    k_v: complex, k_p: complex, model: InnerLoopModel, mode: complex = 0j, k_i: complex = 0.0
) -> Margins:
    """:class:`Margins` of one mode (poles from the Pade form, phase margin from the exact one);
    ``k_i`` the integral action's gain of the mode (0: none)."""
    poles = mode_poles(k_v, k_p, model, k_i)
    mag = np.abs(poles)
    damping = float(np.min(-poles.real / np.where(mag > 0, mag, 1.0)))
    decay = float(np.min(-poles.real))
    lg = loop_gain(_W, k_v, k_p, model, k_i)
    above = np.abs(lg) >= 1.0
    cross = np.flatnonzero(above[:-1] != above[1:])
    pm, wc = 180.0, 0.0
    for k in cross:
        # interpolate |L| = 1 on log |L| between the two samples
        a0, a1 = np.log(np.abs(lg[k])), np.log(np.abs(lg[k + 1]))
        f = a0 / (a0 - a1)
        w = _W[k] + f * (_W[k + 1] - _W[k])
        phase = math.degrees(float(np.angle(loop_gain(w, k_v, k_p, model, k_i))))
        # 180 + arg L, measured from -180 (negative frequencies mirror the phase)
        margin = 180.0 + (phase if w > 0 else -phase)
        margin = (margin + 180.0) % 360.0 - 180.0
        if margin < pm:
            pm, wc = margin, abs(w)
    dm = math.radians(pm) / wc if wc > 0 and pm > 0 else (math.inf if wc == 0 else 0.0)
    # the graph's and the proportional gains' own damping (without the integral: the integral
    # action must meet the same absolute requirement, not one it lowered itself)
    ideal = np.roots(np.array([1.0, k_v, k_p], dtype=complex))
    damping_ideal = float(np.min(-ideal.real / np.maximum(np.abs(ideal), 1e-12)))
    return Margins(damping, pm, wc, dm, complex(mode), decay, damping_ideal)


def worst(margins: list[Margins]) -> Margins:
    """The worst of several modes: the smallest damping ratio, then the smallest phase margin."""
    return min(margins, key=lambda m: m.score)


def _distinct(eigs: ArrayLike) -> list[complex]:
    """The eigenvalues once each (to 1e-6)."""
    out: dict[tuple[float, float], complex] = {}
    for mu in np.asarray(eigs, dtype=complex):
        out.setdefault((round(mu.real, 6), round(mu.imag, 6)), complex(mu))
    return list(out.values())


def _coupling_eigs(lap: FloatArray, weights: FloatArray, leader: int, k_cm: float) -> ComplexArray:
    """Eigenvalues of ``L + (k_cm / w_l) e_l w^T`` (law A's position coupling)."""
    n = lap.shape[0]
    m = np.array(lap, dtype=float)
    m[leader] += k_cm / weights[leader] * np.asarray(weights, dtype=float)
    del n
    return np.linalg.eigvals(m)


def law_a_margins(
    k_pos: float,
    k_vel: float,
    k_cm: float,
    k_angle: float,
    lap: ArrayLike,
    weights: ArrayLike,
    leader: int,
    model: InnerLoopModel,
    g_mps2: float = G_MPS2,
    k_int: float = 0.0,
) -> Margins:
    """Worst-mode :class:`Margins` of law A on a graph (Laplacian, centroid weights, leader);
    ``k_int`` the integral action's (``k_p -> k_p (1 + k_int / s)``, module doc)."""
    lap_a = np.asarray(lap, dtype=float)
    eigs = _coupling_eigs(lap_a, np.asarray(weights, dtype=float), leader, k_cm)
    scale = g_mps2 / k_angle
    return worst(
        [
            mode_margins(scale * k_vel, scale * k_pos * mu, model, mu, k_int * scale * k_pos * mu)
            for mu in _distinct(eigs)
        ]
    )


def law_b_margins(
    kappa: float,
    gamma: float,
    k_cm: float,
    lap: ArrayLike,
    weights: ArrayLike,
    leader: int,
    parent: tuple[int, ...],
    model: InnerLoopModel,
    k_int: float = 0.0,
) -> Margins:
    """Worst-mode :class:`Margins` of law B (parent tree ``parent``, -1 at the leader);
    ``k_int`` the integral action's (module doc)."""
    lap_a = np.asarray(lap, dtype=float)
    n = lap_a.shape[0]
    bmat = np.zeros((n, n))
    for i, p in enumerate(parent):
        if p >= 0:
            bmat[i, p] = 1.0
    coupling = gamma * lap_a
    coupling[leader] += k_cm * np.asarray(weights, dtype=float)
    eigs = np.linalg.eigvals(np.linalg.solve(np.eye(n) - bmat, coupling))
    return worst(
        [
            mode_margins(mu + kappa, mu * (kappa + k_int), model, mu, mu * kappa * k_int)
            for mu in _distinct(eigs)
        ]
    )


def check_margins(
    margins_of: Callable[[dict[str, float]], Margins],
    gains: dict[str, float],
    model: InnerLoopModel,
    damping_min: float = DAMPING_MIN,
    pm_min_deg: float = PM_MIN_DEG,
    prefix: str = "",
) -> Margins:
    """GainError naming the gain unless the loop meets the extended condition (module doc).

    ``margins_of(gains)`` evaluates the law's worst mode. The gain named is the one whose 10 %
    change (down or up) improves the failing figure most, and the message says which way.
    """
    m = margins_of(gains)
    need = min(damping_min, 0.5 * m.damping_ideal)
    if m.stable and m.damping >= need and m.phase_margin_deg >= pm_min_deg:
        return m

    def score(mm: Margins) -> float:
        return min(mm.damping / need, mm.phase_margin_deg / pm_min_deg)

    best = (next(iter(gains)), "lower", -math.inf)
    for name in gains:
        for factor, way in ((0.9, "lower"), (1.1, "raise")):
            s = score(margins_of({**gains, name: gains[name] * factor}))
            if s > best[2]:
                best = (name, way, s)
    name, way, _ = best
    raise GainError(
        prefix + name,
        f"{gains[name]:g} with the {model.describe()}: {m.describe()}; needs damping ratio >= "
        f"{need:.2g} and phase margin >= {pm_min_deg:g} deg ({way} {name})",
    )


def check_laws(
    law_a: Any,
    law_b: Any,
    k_angle: float,
    graph: Any,
    autopilots: Iterable[str],
) -> None:
    """Both laws' gains against every autopilot profile flying (``auto`` counts as px4).

    ``law_a`` / ``law_b`` are :class:`~coordinator.law.gains.LawAGains` / ``LawBGains``; ``graph``
    a :class:`~coordinator.law.graph.Graph`. GainError(``"a.k_pos"``, ...) names law and gain.
    """
    lap = np.asarray(graph.laplacian(), dtype=float)
    w = np.asarray(graph.centroid_weights(), dtype=float)
    leader = int(graph.leader)
    parent = tuple(int(p) for p in graph.parent_tree())
    for name in sorted({"px4" if a == "auto" else a for a in autopilots}):
        model = inner_loop_model(name)

        def a_of(g: dict[str, float], m: InnerLoopModel = model) -> Margins:
            return law_a_margins(
                g["k_pos"], g["k_vel"], g["k_cm"], k_angle, lap, w, leader, m, k_int=g["k_int"]
            )

        def b_of(g: dict[str, float], m: InnerLoopModel = model) -> Margins:
            return law_b_margins(
                g["kappa"], g["gamma"], g["k_cm"], lap, w, leader, parent, m, k_int=g["k_int"]
            )

        check_margins(
            a_of,
            {"k_pos": law_a.k_pos, "k_vel": law_a.k_vel, "k_cm": law_a.k_cm, "k_int": law_a.k_int},
            model,
            prefix="a.",
        )
        check_margins(
            b_of,
            {"kappa": law_b.kappa, "gamma": law_b.gamma, "k_cm": law_b.k_cm, "k_int": law_b.k_int},
            model,
            prefix="b.",
        )

r"""The gains of the paper's two laws and of the inner loop they assume, their checks, and the
default gains per autopilot profile (SI, paper axes; the laws are :mod:`coordinator.law.law_a`
and :mod:`coordinator.law.law_b`).

**Gains and stability.** The outer pair seen by the position double integrator is
``(k_vel g/k3, k_pos g/k3)``, so condition (8) reads ``(k_vel g/k3)^2 >= 2 k_pos g/k3``; the
saturation levels need ``m_vel > m_pos`` and ``(m_pos + m_vel)/k3 <= tilt_max`` so that the tilt
bound never clips the law's own saturations. Per Laplacian eigenvalue ``lambda`` the linearised
loop ``x'' = -g theta``, ``theta'' = -k4 theta' - k3 theta + k2 x' + k1 lambda x`` has the
characteristic polynomial ``s^4 + k4 s^3 + k3 s^2 + g k2 s + g k1 lambda``; it must be Hurwitz for
every eigenvalue (complex for the directed cycle), checked numerically by
:func:`check_law_a_stability`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from coordinator.errors import GainError
from coordinator.law.saturation import check_pair

G_MPS2 = 9.81


#: the gains that may be 0 (off): the integral action's ``k_int`` and the disturbance observer's
#: ``k_obs`` (every other gain and level must be positive)
NONNEGATIVE_GAINS = frozenset({"k_int", "k_obs"})
#: the disturbance observer's fastest bandwidth (rad/s): a quarter of the default attitude loop's
#: double pole (8 rad/s, :class:`InnerLoop`), so the loop the observer closes stays slower than
#: the one it relies on; its largest Euler gain per cycle, ``3 k_obs dt``, is then 0.12 at 50 Hz
#: (and the discrete observer stays stable up to the 0.2 s gap after which a cycle re-seeds it)
K_OBS_MAX_RADPS = 2.0
#: the add-ons' fields, the integral action's and the disturbance observer's: a swarm file that
#: sets any other gain of a law gets these from the class defaults (off), not from its autopilot
#: profile, unless it sets them too (a profile's ``k_int`` was chosen by the margins for the
#: profile's own proportional gains, and a file that writes the paper's gains flies the paper's
#: law); writing only add-on fields keeps the profile's proportional gains and other add-ons
ADD_ON_GAINS = frozenset({"k_int", "int_max_rad", "k_obs", "obs_max_rad"})


def gain_range(name: str) -> dict[str, Any]:
    """The range a file's gain ``name`` must be in, as keyword arguments of a numeric field
    reader (:meth:`coordinator.tomlread.Table.num`): ``>= 0`` for :data:`NONNEGATIVE_GAINS`,
    else ``> 0``."""
    return {"min_value": 0.0} if name in NONNEGATIVE_GAINS else {"positive": True}


def _positive(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if not isinstance(value, (int, float)):
            continue
        if f.name in NONNEGATIVE_GAINS:
            if not (math.isfinite(value) and value >= 0):
                raise GainError(f.name, f"must be a finite number >= 0, got {value!r}")
        elif not (math.isfinite(value) and value > 0):
            raise GainError(f.name, f"must be a positive finite number, got {value!r}")


def _check_observer(k_obs: float, obs_max_rad: float, tilt_max_rad: float) -> None:
    """GainError unless ``k_obs <= K_OBS_MAX_RADPS`` and ``obs_max_rad < tilt_max_rad`` (the
    estimate is clipped as a tilt, and ``g tan`` of it must stay a bound below the tilt limit)."""
    if k_obs > K_OBS_MAX_RADPS:
        raise GainError(
            "k_obs",
            f"{k_obs:g} rad/s is above {K_OBS_MAX_RADPS:g} rad/s: the disturbance observer must "
            "stay slower than the attitude loop it relies on",
        )
    if not obs_max_rad < tilt_max_rad:
        raise GainError(
            "obs_max_rad",
            f"{obs_max_rad:g} rad must be below the tilt limit {tilt_max_rad:.4f} rad "
            f"({math.degrees(tilt_max_rad):.0f} deg)",
        )


@dataclass(frozen=True)
class InnerLoop:
    """The vehicle's inner roll/pitch loop as numbers (vehiclesim's InnerLoopGains, copied in).

    ``tau = -sat(k_rate * rate, m_rate) - sat(k_angle * (angle - angle_d), m_angle)``, rad/s^2;
    ``tilt_max_rad`` bounds every roll/pitch target.
    """

    k_rate: float = 16.0  # k4, 1/s
    k_angle: float = 64.0  # k3, 1/s^2
    m_rate: float = 60.0  # M4, rad/s^2
    m_angle: float = 40.0  # M3, rad/s^2
    tilt_max_rad: float = math.pi / 10

    def validate(self) -> None:
        _positive(self)
        if self.tilt_max_rad >= math.pi / 2:
            raise GainError("tilt_max_rad", f"must be below pi/2, got {self.tilt_max_rad!r}")


@dataclass(frozen=True)
class LawAGains:
    """The paper's saturated law (23)-(24), (26)-(28); SI, paper axes.

    ``k_pos``, ``k_vel``, ``m_pos``, ``m_vel`` are k1, k2, M1, M2 of the outer half (units of the
    torque, rad/s^2 per m and per m/s); ``k_cm`` (1/s after the k1/k2 reduction) and ``m_cm`` (m)
    are eq. (26)'s gain and saturation level.

    Defaults: k_pos 3.9 and k_vel 13 make the outer pair seen by the position ``(k_vel g/k3,
    k_pos g/k3) = (1.99 /s, 0.60 /s^2)`` with k3 = 64: condition (8) holds with margin 3.3, the
    4th-order loop stays Hurwitz up to Laplacian eigenvalues |lambda| ~ 11, and (m_pos + m_vel)/k3
    = 0.3125 rad sits just inside the paper's pi/10. k_cm = 1 puts the centroid loop, of rate
    (k_pos/k_vel) k_cm, at 0.3 /s (a 3.3 s time constant; 0.5 would double it, 2 would double
    the leader's pull u_1 = N k_cm e_cm and so the formation's deformation while the centroid
    lags); m_cm = 1 m bounds u_1 to N k_cm m_cm = 3 m.

    ``k_int`` (1/s, 0 = off) and ``int_max_rad`` are the integral action
    (:func:`coordinator.law.terms.law_a_int`): a per-vehicle tilt ``z`` added to ``p / k3``,
    ``z' = k_int k_pos e / k3`` while nothing saturates, ``|z| <= int_max_rad`` per axis. It puts
    a zero at ``s = -k_int`` in the position loop, ``k_pos -> k_pos (1 + k_int / s)``, and in the
    steady state ``e = 0`` with ``z`` the vehicle's trim tilt.

    ``k_obs`` (rad/s, 0 = off; at most :data:`K_OBS_MAX_RADPS`) and ``obs_max_rad`` are the
    disturbance observer (:func:`coordinator.law.terms.observe`): per vehicle and axis it estimates
    the acceleration ``d`` its measured attitude does not explain, ``x'' = -g tan(q_meas) + d``
    (a trim tilt, an estimator's tilt error, drag), and the attitude target flies ``acc - d^``;
    ``|d^| <= g tan(obs_max_rad)``. It leaves the law's loop as it is (the derivation is there).
    While the reference moves at speed V the formation deforms by about L^+ b N V k_vel/k_pos
    whatever k_cm: law A suits slow references (the paper's "small bias").
    """

    k_pos: float = 3.9
    k_vel: float = 13.0
    m_pos: float = 8.0
    m_vel: float = 12.0
    k_cm: float = 1.0
    m_cm: float = 1.0
    k_int: float = 0.0
    int_max_rad: float = math.radians(3.0)
    k_obs: float = 0.0
    obs_max_rad: float = math.radians(5.0)

    def validate(
        self,
        inner: InnerLoop | None = None,
        g_mps2: float = G_MPS2,
        laplacian_eigs: ArrayLike | None = None,
    ) -> None:
        """Raise :class:`GainError` naming the field that breaks a condition (see module doc)."""
        inner = inner or InnerLoop()
        _positive(self)
        _check_observer(self.k_obs, self.obs_max_rad, inner.tilt_max_rad)
        inner.validate()
        scale = g_mps2 / inner.k_angle
        check_pair(self.k_pos * scale, self.k_vel * scale, self.m_pos, self.m_vel)
        if self.m_pos + self.m_vel > inner.k_angle * inner.tilt_max_rad * (1 + 1e-9):
            raise GainError(
                "m_vel",
                f"(m_pos + m_vel)/k_angle = {(self.m_pos + self.m_vel) / inner.k_angle:.4f} rad "
                f"exceeds tilt_max {inner.tilt_max_rad:.4f} rad "
                f"({math.degrees(inner.tilt_max_rad):.0f} deg; lower m_pos / m_vel or raise "
                "law.tilt_max_deg)",
            )
        if laplacian_eigs is not None:
            check_law_a_stability(self, inner, laplacian_eigs, g_mps2)


@dataclass(frozen=True)
class LawBGains:
    """The xi law (29)-(33), (39)/(44); SI, paper axes.

    ``kappa`` (1/s) is the rate at which x~ follows xi, ``gamma`` (1/s) the consensus gain on xi,
    ``k_cm`` (1/s) and ``m_cm`` (m/s) the leader's saturated centroid loop on xi.

    Defaults: kappa = 1 and k_cm = 1 keep both cascaded first-order loops at 1 s, slower than the
    attitude loop (k3 = 64, k4 = 16: double pole at 8 rad/s) so the double-integrator model the
    law assumes holds; gamma = 1.5 makes the disagreement modes of the paper's graphs (eigenvalues
    of -gamma (I - B)^{-1} L: -1.5 for both the chain and the directed cycle) settle
    formation errors of ~2 m below 5 cm in ~10 s; m_cm = 2 m/s bounds the xi error the leader
    reacts to.

    ``k_int`` (1/s, 0 = off) and ``int_max_rad`` are the integral action
    (:func:`coordinator.law.terms.law_b_int`): a per-vehicle acceleration ``w`` added to the
    command, ``w' = k_int f`` with ``f`` the vehicle's own feedback (``-gamma sum_j (xi_i -
    xi_j)``, the leader's plus ``-k_cm sat(xi_cm - xi_cm^d, m_cm)``) while nothing saturates,
    ``|w| <= g tan(int_max_rad)`` per axis. It multiplies the coupling by ``(1 + k_int / s)``; in
    the steady state every ``f = 0`` (formation and centroid exact).

    ``k_obs`` and ``obs_max_rad``: the disturbance observer, as for :class:`LawAGains`.
    """

    kappa: float = 1.0
    gamma: float = 1.5
    k_cm: float = 1.0
    m_cm: float = 2.0
    k_int: float = 0.0
    int_max_rad: float = math.radians(3.0)
    k_obs: float = 0.0
    obs_max_rad: float = math.radians(5.0)

    def validate(self, inner: InnerLoop | None = None) -> None:
        """Raise :class:`GainError` naming the field: every gain positive (the add-ons >= 0), the
        observer's clip below ``inner``'s tilt limit."""
        _positive(self)
        _check_observer(self.k_obs, self.obs_max_rad, (inner or InnerLoop()).tilt_max_rad)


#: Default gains per autopilot profile, chosen from its inner-loop model by the margins of
#: :mod:`coordinator.law.margins` on the paper's triangle (directed cycle, leader 1). A velocity
#: estimate biased by ``b`` offsets a mode by ``k_v b / k_p`` (law A: ``k_vel / (k_pos mu)``; law
#: B: ``1/kappa + 1/mu``), so each profile takes the stiffest position loop its lag allows:
#: ``px4`` (PX4 SITL's EKF velocity wanders by ~0.2 m/s) law A k_pos 10, k_vel 16, k_cm 1
#: (damping 0.42, phase margin 29 deg, delay margin 249 ms; bias gain 3.3 -> 1.6 s) and law B
#: kappa = gamma = k_cm = 1.75 (damping 0.32, 29 deg, 2.0 -> 1.14 s; see below); ``paper`` keeps
#: the class defaults, whose margins also hold on the paper's chain, and so does ``ardupilot``'s
#: law B.
#: Why law A's px4 k_pos is at the margins' edge (flown, docs/sitl-figures.md): each PX4 SITL
#: vehicle holds still only at a steady tilt of 0.1-2.5 deg (a trim, different at every boot), and
#: law A, proportional in position, holds a tilt only with a steady consensus error: in the hold
#: ``k_pos (M (x - s))_i = k3 tilt_i``, about ``k3 / (k_pos |mu|)`` = 6.5 cm per degree at k_pos 10
#: (10.8 at the former k_pos 6), which predicts the measured hold offsets (46 of 54 within 2 cm).
#: The stiffer set nearly halved law A's hold on PX4 SITL (short mission 9.7-12.9 cm against
#: 16.6-23.4) and raised its closest pair (0.41-0.65 m against 0.10-0.30 m).
#: Why ``ardupilot``'s law A is k_pos 6, k_vel 11, m_pos 10, m_vel 10.1, m_cm 2 (flown on 3
#: ArduCopter SITL instances, the paper mission, docs/sitl-figures.md): ArduCopter holds the
#: triangle to 0.4 cm by itself, so law A's errors there are mostly its own. (1) The class defaults
#: held 14 cm (k_vel / k_pos = 3.3: the ramp's deformation ``L^+ b N V k_vel / k_pos`` still
#: decaying through the hold); (2) with homes 5 m apart (10 m across) the form step's 20 s ended
#: 1 m off: a vehicle far from its slot cruises where ``sat(k_pos e, m_pos)`` is saturated and
#: ``k_vel v`` balances it, at ``m_pos / k_vel`` (0.62 m/s at the defaults, 0.5 at px4's 10 / 16,
#: which ended 1.2 m off), less ArduCopter's drag, and the leader drags the centroid no faster
#: than ``(k_pos / k_vel) k_cm m_cm``. The set raises the cruise to 10 / 11 = 0.91 m/s (m_pos +
#: m_vel = 20.1 = k3 pi/10, the tilt condition's edge; m_vel > m_pos) and the centroid's to
#: 1.09 m/s, and lowers k_vel / k_pos to 1.8. Flown at 1x, homes 5 m / 0 m apart: the form step
#: ends 2.1 / 4.0 (again 2.9) cm off over its last 2 s (formed 17.1 s into it with homes 5 m
#: apart), hold 3.2 / 3.2 (2.8) cm, closest pair after it 0.69 / 0.67 m (the defaults: 100 / 4.6 cm,
#: 14 / 14 cm, 0.59 m). Its price is damping: 0.41 with an ideal loop, 0.37 on ArduCopter's
#: (phase margin 36 deg, delay margin 428 ms); k_pos 8, k_vel 12 formed as fast with 0.31 / 30
#: deg, k_pos 8, k_vel 14 (0.46 / 39 deg) only at 19.9 s, the last sample of the step. What is
#: left with homes together is a slowly decaying offset of two followers (4-7 cm, about 1 / k_pos:
#: 2.7 cm at k_pos 10), a small trim as on PX4.
#: Why ``px4``'s law B is kappa = gamma = k_cm = 1.75 (flown on 3 PX4 SITL instances, the paper
#: mission, homes 0 m and 5 m apart, docs/sitl-figures.md): law B has the same trim limit as law A.
#: A vehicle holding still at its trim tilt theta commands ``u = g theta``, and in the steady state
#: ``u = -C kappa x~`` (``C = (I - B)^-1 (gamma L + k_cm e_l w^T)``, modes gamma and k_cm), so each
#: mode holds the offset ``g theta / (kappa mu)``: 9.1 cm per degree at the former kappa 1.25,
#: gamma 1.5, k_cm 1.5, 5.6 at 1.75 / 1.75 / 1.75; it predicted every vehicle's mean hold offset
#: within 0.6 cm (centroid included). The former set held 8.7-17.4 cm with a sinusoid centroid
#: RMS of 14-23 cm; this set (4 flights) holds 5.5-7.9 cm, sinusoid centroid 5.3-13.5 cm (the
#: 13.5 with an 8 cm centroid trim offset), form end 4.2-13.9 cm (PX4's floor 14.0), closest pair
#: 0.72-0.91 m. Its price is damping 0.32 on PX4's fitted loop (1.0 with an ideal one), phase
#: margin 29 deg, delay margin 150 ms (score 1.29); kappa = gamma = k_cm = 2 fails margins.py's
#: condition (damping 0.24, 23 deg), and equal gains give the most stiffness per margin (kappa 1.5,
#: gamma 2 has the same margins with 7.6 cm per degree in its centroid mode). m_cm stays 2 m/s.
#: Why ``px4``'s law B has the integral action k_int = 0.4 (int_max_rad 5 deg) and law A none
#: (flown on 3 PX4 SITL instances, the paper mission, docs/sitl-figures.md "Integral action on
#: PX4 SITL"): an integrator of each vehicle's own feedback (terms.law_a_int / law_b_int) holds
#: the trim in its state, so the steady state needs no formation or centroid error (law A:
#: ``z_i = theta_i``; law B: ``w_i = g tan(theta_i) - xi'_parent``, up to two trims, hence its 5
#: deg clip). margins.py prices it (L = G (k_v s^2 + k_p s + k_i) / s^3): law B 0.4 keeps damping
#: 0.31 (0.32 without), phase margin 25 deg (29), delay margin 133 ms (150), and removes a trim at
#: 0.70 /s. Flown, homes 0 / 5 m: form end 2.9 / 3.8 cm (formed 16.3 / 19.5 s), hold 3.9 / 3.9 cm,
#: sinusoid centroid 5.9 / 4.2 cm, closest pair after the form step 0.89 / 0.91 m, every Done-when
#: bullet (before: hold 5.5-7.9, sinusoid centroid 5.3-13.5, form end 4.2-13.9). Law A's best by
#: margins.py, k_int 0.3 (damping 0.32, 28 deg, slowest pole 0.36 /s), and 0.1 held 15.1 and 19.5
#: cm (8.7-19.6 without): in law A's hold its integrator had to move 3-4 deg within 15 s, so the
#: tilt law A needs there after the ramp is not a steady trim, and the integral's phase lag feeds
#: its slow (8-14 s) oscillation; law A's ``px4`` k_int stays 0.
#: Why ``px4``'s law A has the disturbance observer k_obs = 2 rad/s and m_pos 10, m_vel 10.1,
#: m_cm 2 (flown on 3 PX4 SITL instances, the paper mission, docs/sitl-figures.md "Disturbance
#: observer on PX4 SITL"): the tilt law A holds on PX4 is not a trim but PX4 SIH's attitude
#: estimate drifting off its truth while formup flies it (0.0-0.1 deg in PX4's own hover before
#: OFFBOARD, 0.1-2 deg later, moving from step to step). The observer (terms.observe) estimates,
#: per vehicle, the acceleration its measured attitude does not explain and the attitude target
#: cancels it, outside the formation's loop (margins unchanged). With set F and k_obs 2, homes
#: 0 m: hold 6.3 / 5.9 cm (8.7-19.6 before), closest pair after the form step 0.64 / 0.64 m
#: (0.45-0.47), form end 7.3 / 4.9 cm; k_obs 1 held 10.1 cm. Homes 5 m apart, the form step's
#: 20 s are too short for F's cruise (m_pos / k_vel = 0.5 m/s: 91 cm off at its end); the larger
#: levels (cruise 0.63 m/s, the leader's centroid pull doubled; the linear loop unchanged) end it
#: 33 cm off, still not formed, with hold 7.0 cm and closest pair 0.68 m, and with homes 0 m hold
#: 5.7 cm, pair 0.60 m, form end 6.0 cm; a softer set (k_pos 6, k_vel 12, cruise 0.83 m/s) ended
#: it 51 cm off and held 12.2 cm.
#: Why ``px4``'s law A has m_pos 16, m_vel 17.4 and the ``px4`` tilt limit is 30 deg
#: (:data:`PROFILE_TILT_MAX_RAD`; flown as above, "Tilt limit on PX4 SITL"): law A's cruise is
#: ``m_pos / k_vel`` and its levels are bound by ``m_pos + m_vel <= k3 tilt_max``, so at the
#: paper's pi/10 no level set with PX4's stiff k_vel = 16 cruises above 0.63 m/s, and softer
#: k_vel lost the hold. With 30 deg (PX4's own MPC_TILTMAX_AIR is 45) the levels 16 / 17.4
#: cruise at 1.0 m/s, the linear loop unchanged; the largest tilt PX4 measured in these flights
#: was 14.2 deg (the form step with homes 5 m apart), inside the former bound too: the larger
#: limit admits the levels (the sum is reached only moving fast away from the slot). Homes 5 m
#: apart the form step ends 10.5 / 8.8 cm off (within PX4's 14 cm floor; 33 cm before), hold
#: 7.1 / 8.4 cm, closest pair after it 0.66 / 0.68 m; homes 0 m form end 8.9 cm, hold 5.6 cm,
#: pair 0.66 m (6.0, 5.7, 0.60 before).
PROFILE_GAINS: dict[str, tuple[LawAGains, LawBGains]] = {
    "paper": (LawAGains(), LawBGains()),
    "px4": (
        LawAGains(k_pos=10.0, k_vel=16.0, m_pos=16.0, m_vel=17.4, k_cm=1.0, m_cm=2.0, k_obs=2.0),
        LawBGains(kappa=1.75, gamma=1.75, k_cm=1.75, k_int=0.4, int_max_rad=math.radians(5.0)),
    ),
    "ardupilot": (
        LawAGains(k_pos=6.0, k_vel=11.0, m_pos=10.0, m_vel=10.1, k_cm=1.0, m_cm=2.0),
        LawBGains(),
    ),
}


#: the largest tilt limit a swarm file may set (deg): PX4's default MPC_TILTMAX_AIR (ArduCopter's
#: ANGLE_MAX is 30); holding altitude there takes 1/cos(45 deg) = 1.41 x hover thrust, inside
#: :class:`coordinator.law.outer.OuterGains`' ceiling of 2
TILT_MAX_DEG_LIMIT = 45.0
#: The tilt limit per autopilot profile (rad): the bound of every roll/pitch target the laws send
#: (:attr:`InnerLoop.tilt_max_rad`, law A's ``(m_pos + m_vel) / k3 <= tilt_max``, law B's norm
#: clip ``g tan(tilt_max)``); the paper's pi/10 unless the profile says otherwise (``px4``: 30
#: deg, for its law A's levels; see above).
PROFILE_TILT_MAX_RAD: dict[str, float] = {"paper": math.pi / 10, "px4": math.radians(30.0),
                                          "ardupilot": math.pi / 10}  # fmt: skip


def profile_name(autopilots: Any) -> str:
    """The gain profile of a swarm's autopilots (``auto`` is px4): one autopilot kind, its own
    profile if there is one; a mix, or a kind without a profile: ``paper`` (the softest set)."""
    names = {"px4" if a == "auto" else str(a) for a in autopilots}
    if len(names) == 1 and (name := names.pop()) in PROFILE_GAINS:
        return name
    return "paper"


def profile_gains(autopilots: Any) -> tuple[LawAGains, LawBGains]:
    """Default (law A, law B) gains for a swarm's autopilots (:func:`profile_name`)."""
    return PROFILE_GAINS[profile_name(autopilots)]


def profile_inner(autopilots: Any) -> InnerLoop:
    """The inner loop the laws assume for a swarm's autopilots: the default gains with the
    profile's tilt limit (:data:`PROFILE_TILT_MAX_RAD`)."""
    return InnerLoop(tilt_max_rad=PROFILE_TILT_MAX_RAD[profile_name(autopilots)])


def check_law_a_stability(
    gains: LawAGains, inner: InnerLoop, laplacian_eigs: ArrayLike, g_mps2: float = G_MPS2
) -> None:
    """GainError("k_pos") unless ``s^4 + k4 s^3 + k3 s^2 + g k2 s + g k1 lambda`` is Hurwitz for
    every non-zero Laplacian eigenvalue ``lambda`` (complex allowed)."""
    for lam in np.atleast_1d(np.asarray(laplacian_eigs, dtype=complex)):
        if abs(lam) < 1e-9:
            continue
        poly = [1.0, inner.k_rate, inner.k_angle, g_mps2 * gains.k_vel, g_mps2 * gains.k_pos * lam]
        worst = float(np.max(np.roots(poly).real))
        if worst >= 0.0:
            raise GainError(
                "k_pos",
                f"linearised loop unstable for Laplacian eigenvalue {lam:.3g} "
                f"(root real part {worst:.3g} >= 0); lower k_pos or raise k_vel",
            )

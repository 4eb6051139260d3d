"""The estimator's error: what a real autopilot's state estimate adds to the truth it flies.

A real autopilot reports its estimator's state, not the truth: PX4 SITL's EKF2 position estimate
wanders 10-22 cm RMS per axis from SIH's truth, and its horizontal velocity disagrees with its own
position's derivative by tens of cm/s; ArduCopter SITL's EKF3 velocity carries a steady bias of a
few cm/s. vehiclesim integrates the truth; an :class:`EstimatorError` is added to what it
*reports* (LOCAL_POSITION_NED, GLOBAL_POSITION_INT: :meth:`vehiclesim.fleet.Fleet.snapshot`),
never to the dynamics. Pure numpy: no I/O, no clock; the caller gives ``dt`` and a seeded
:class:`numpy.random.Generator`.

The model, per vehicle and per NED axis (independent)
------------------------------------------------------
The position error ``e_p`` (m) is a second-order Gauss-Markov process, a damped oscillator driven
by white noise::

    e_p'' + 2 zeta wn e_p' + wn^2 e_p = w(t)

stationary with RMS ``sigma_p`` (the white noise's intensity ``4 zeta wn^3 sigma_p^2``), its
derivative's RMS ``wn sigma_p``, its autocorrelation ``exp(-zeta wn t) (cos(wd t) + zeta wn / wd
sin(wd t))``, ``wd = wn sqrt(1 - zeta^2)``: smooth, as an EKF's estimate is (a first-order process
of the same 1/e time would jump 3-7 times more per 20 ms than PX4's does), and it swings back
(the EKF's GPS fusion pulls it in: PX4's autocorrelation is negative at 10 s).

The velocity error (m/s) is that process's derivative plus an independent first-order
Gauss-Markov process ``b`` (RMS ``sigma_b``, correlation time ``tau_b``) plus a constant
``bias``::

    e_v = e_p' + b + bias,     b' = -b / tau_b + white

so the reported velocity agrees with the reported position's derivative only in part, as PX4's.
Reported: ``pos = truth_pos + e_p``, ``vel = truth_vel + e_v``.

Vehicles are not independent: a fraction ``common`` of each axis's variance is one process shared
by the whole fleet (``e_i = sqrt(1 - common) u_i + sqrt(common) c``, every ``u_i`` and ``c`` a
process of the model above: the same RMS and autocorrelation). PX4 SITL instances started
together err alike (the cross-vehicle correlation of the recording: north 0.15, east 0.62, down
0.31), which halves what the error adds to a formation's spread along east
(``var(e_i - e_j) = 2 sigma_p^2 (1 - common)``) and puts it in the centroid instead.

Discretisation: exact for any step ``dt`` (s). The oscillator's transition is
``Phi = exp(A dt)``, ``A = [[0, 1], [-wn^2, -2 zeta wn]]`` (closed form for 2 x 2), its noise
covariance ``P - Phi P Phi^T`` with the stationary ``P = diag(sigma_p^2, wn^2 sigma_p^2)``;
``b``'s ``exp(-dt / tau_b)`` and ``sigma_b^2 (1 - exp(-2 dt / tau_b))``. The state starts in the
stationary distribution (no warm-up).

The models (:data:`MODELS`)
---------------------------
``px4-sih``: fitted by ``tests/data/fit_estimator.py`` to ``tests/data/px4_sitl_estimator.npz``
(2026-12-17: 3 PX4 SITL instances, SIH, each holding its slot of a 1 m triangle at 2 m with OFFBOARD
position setpoints, 99 s at 50 Hz; LOCAL_POSITION_NED against HIL_STATE_QUATERNION)::

    axis    sigma_p   wn       zeta   sigma_b    tau_b   common   (1/e time of e_p; e_v RMS)
    north   9.8 cm    0.35/s   0.47   13.1 cm/s  3.4 s   0.15     (4.2 s; 13.6 cm/s)
    east   21.8 cm    0.30/s   0.35   29.6 cm/s  3.8 s   0.62     (4.5 s; 30.3 cm/s)
    down    6.3 cm    1.32/s   0.60    3.6 cm/s  1.1 s   0.31     (1.2 s;  9.1 cm/s)

(per vehicle sigma_p north 9.1-10.4 cm, east 16.2-27.2 cm; the autocorrelation's fit residual
0.016 / 0.051 / 0.090; the correlation of the 1 s-smoothed e_p' with e_v is 0.34-0.40 where the
model gives 0.21-0.25 horizontally; the down axis is fitted poorly, 0.92, and matters least).

``ardupilot-sitl``: ``tests/data/ardupilot_sitl_estimator.npz`` (2026-12-17: 3 ArduCopter SITL
instances in GUIDED, each holding 2 m by itself, 90 s at 50 Hz; LOCAL_POSITION_NED against
SIM_STATE): the velocity error is a steady bias, the same on every instance, north -1.52, east
+1.79, down 0.0 cm/s (RMS about it 0.2 cm/s; ``ardupilot_sitl_attitude.npz`` gave -1.4, +1.5);
the position error is 0.8 / 0.6 / 0.5 cm RMS (1/e time 0.85 s), left out: below a centimetre,
and a poor fit of the oscillator (residual 0.18).

``px4-sih-trim``: ``px4-sih``'s position and velocity error, and of its tilt error (below) only
the constant per-vehicle trim, without the wander: a flight meets the same trims whatever the
machine's load (the wander's realization at the mission's start depends on how long sim time ran
free on the ground, :mod:`vehiclesim.sync`), for tests of what cancels a trim.

``none``: no error (vehiclesim's default; the offline runner has none).

The attitude estimate's tilt (:class:`TiltError`, opt-in: ``estimator_tilt``)
-----------------------------------------------------------------------------
PX4 SIH's roll and pitch estimate is off SIH's truth by degrees (``tests/data/
px4_sitl_tilt_error.npz``, the same hold, 68 s: per vehicle a near-constant -1.4 to +1.6 deg roll,
-2.2 to +1.6 deg pitch, RMS of the six means 1.39 deg; about them roll 0.86 deg RMS with a 1/e
time of 2.8 s, pitch 1.07 deg, 6.5 s; yaw 4-10 deg, left out). The autopilot levels its estimate,
so the truth tilts by minus the error, and that is a horizontal acceleration of ``g`` times it
(0.24 m/s^2 per 1.4 deg), which no reported-only model can give. With ``estimator_tilt`` the
fleet's inner loop acts on the estimated attitude (truth + :attr:`EstimatorError.tilt_err_rad`)
and ATTITUDE reports it: this, unlike the position and velocity error, changes the dynamics. In
formup's OFFBOARD flights the error is of the same size but not the same process
(``tests/data/px4_sitl_tilt_formup.npz``: about 0 on the ground, 1-2.4 deg of roll in flight,
alike across vehicles while they manoeuvre together: it follows the motion), so this model is an
experiment: against formup's proportional law B it brought vehiclesim's hold formation RMS to
the SITL's (8.5-22 cm over three seeds against 5.4-9.2 cm) but overshot the form and sinusoid
figures 1.5-2.5 times. Against the px4 profile's law B with integral action (``k_int`` 0.4) every
figure is within 1.6 times the SITL's (hold 4.0-4.5 cm against 2.5-4.0), and
tests/sitl/test_vehiclesim_vs_sitl.py flies PX4's comparison with it.

The errors of the vehicles of one SITL run are alike: after 12 s, two vehicles' errors correlate
0.40 (roll) and 0.63 (pitch) on average in the hold recording, 0.70 and 0.42 in formup's flight
(3 vehicles, so each figure is a mean of 3 pairs; from 30 s on 0.34 / 0.23 and 0.68 / 0.17). The
model shares ``TiltError.common`` = 0.45 of the wander's variance among every vehicle of a fleet
(one more process, as the position error's ``common``); the per-vehicle constant stays
independent (the recorded means differ in sign). A shared error moves the vehicles together,
not apart, so it costs the centroid, not the formation: PX4's law B comparison (seeds 0 / 1 / 2)
went from form RMS 20.6 / 19.2 / 12.2 cm (median 19.2) to 19.8 / 14.1 / 16.6 (16.6), formed at
never / 10.7 / 9.9 s (never / 13.5 / never before), against the SITL's 15.0-18.1 cm and
10.4-14.8 s. The shared process is drawn only when ``common`` is not 0, so a model without one
keeps its seeds' draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class AxisError:
    """The error model of one NED axis (see the module doc): the position error's RMS
    ``sigma_p_m`` (m), natural frequency ``wn_radps`` (rad/s) and damping ``zeta`` (< 1); the
    velocity error's own first-order part, RMS ``sigma_b_mps`` (m/s) and correlation time
    ``tau_b_s`` (s); a constant velocity bias ``bias_mps`` (m/s); ``common``, the fraction of
    the variance shared by every vehicle of the fleet (0: independent vehicles)."""

    sigma_p_m: float
    wn_radps: float
    zeta: float
    sigma_b_mps: float
    tau_b_s: float
    bias_mps: float = 0.0
    common: float = 0.0


@dataclass(frozen=True)
class TiltError:
    """The attitude estimate's roll and pitch error (rad): per vehicle a constant drawn with RMS
    ``bias_rad``, plus per axis a first-order Gauss-Markov process (RMS ``sigma_rad``,
    correlation time ``tau_s``, roll then pitch), of whose variance the fraction ``common`` is
    one process shared by every vehicle of the fleet (0: independent vehicles)."""

    bias_rad: float
    sigma_rad: tuple[float, float]
    tau_s: tuple[float, float]
    common: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class EstimatorModel:
    """One autopilot's estimator error: north, east, down; and its attitude estimate's tilt
    error (None: none), which only a fleet with ``estimator_tilt`` flies on."""

    name: str
    axes: tuple[AxisError, AxisError, AxisError]
    tilt: TiltError | None = None


PX4_SIH = EstimatorModel(
    "px4-sih",
    (
        AxisError(0.098, 0.35, 0.47, 0.131, 3.4, common=0.15),
        AxisError(0.218, 0.30, 0.35, 0.296, 3.8, common=0.62),
        AxisError(0.063, 1.32, 0.60, 0.036, 1.1, common=0.31),
    ),
    TiltError(
        math.radians(1.39), (math.radians(0.86), math.radians(1.07)), (2.8, 6.5), (0.45, 0.45)
    ),
)

ARDUPILOT_SITL = EstimatorModel(
    "ardupilot-sitl",
    (
        AxisError(0.0, 1.0, 0.5, 0.0, 1.0, bias_mps=-0.0152),
        AxisError(0.0, 1.0, 0.5, 0.0, 1.0, bias_mps=0.0179),
        AxisError(0.0, 1.0, 0.5, 0.0, 1.0, bias_mps=0.0),
    ),
)

#: PX4 SIH's position and velocity error with only the constant part of its tilt error (each
#: vehicle's trim of RMS 1.39 deg, no wander): the trim a disturbance observer is built to cancel,
#: the same whatever the machine's load does to the time a flight spends on the ground (the
#: wander's realization at the mission's start depends on it; vehiclesim.sync runs free there)
PX4_SIH_TRIM = EstimatorModel(
    "px4-sih-trim",
    PX4_SIH.axes,
    TiltError(math.radians(1.39), (0.0, 0.0), (2.8, 6.5)),
)

#: the models by name (``--estimator``); ``none``: report the truth
MODELS: dict[str, EstimatorModel | None] = {
    "none": None,
    PX4_SIH.name: PX4_SIH,
    PX4_SIH_TRIM.name: PX4_SIH_TRIM,
    ARDUPILOT_SITL.name: ARDUPILOT_SITL,
}


def oscillator_transition(wn: float, zeta: float, dt: float) -> NDArray[np.float64]:
    """``exp(A dt)`` of ``A = [[0, 1], [-wn^2, -2 zeta wn]]`` (0 <= zeta < 1), closed form:
    ``exp(-zeta wn dt) (cos(wd dt) I + sin(wd dt) / wd (A + zeta wn I))``."""
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    wd = wn * math.sqrt(1.0 - zeta**2)
    return math.exp(-zeta * wn * dt) * (
        math.cos(wd * dt) * np.eye(2) + math.sin(wd * dt) / wd * (a + zeta * wn * np.eye(2))
    )


class EstimatorError:
    """The estimator error of ``n`` vehicles under ``model`` (arrays over vehicles and axes).

    ``pos_err_m`` (N, 3) and ``vel_err_mps`` (N, 3) are the current errors (NED, m and m/s);
    :meth:`step` advances them by ``dt`` seconds, drawing from ``rng`` only.
    """

    def __init__(self, n: int, model: EstimatorModel, rng: np.random.Generator) -> None:
        for name, ax in zip("NED", model.axes, strict=True):
            if not (ax.sigma_p_m >= 0 and ax.wn_radps > 0 and 0 <= ax.zeta < 1):
                raise ValueError(
                    f"estimator {model.name}: axis {name}: need sigma_p >= 0, wn > 0, 0 <= zeta < 1"
                )
            if not (ax.sigma_b_mps >= 0 and ax.tau_b_s > 0 and 0 <= ax.common <= 1):
                raise ValueError(
                    f"estimator {model.name}: axis {name}: need sigma_b >= 0, tau_b > 0, "
                    "0 <= common <= 1"
                )
        self.model = model
        self.rng = rng
        axes = model.axes
        self._sp = np.array([a.sigma_p_m for a in axes])
        self._wn = np.array([a.wn_radps for a in axes])
        self._sb = np.array([a.sigma_b_mps for a in axes])
        self._bias = np.array([a.bias_mps for a in axes])
        common = np.array([a.common for a in axes])
        self._own = np.sqrt(1.0 - common)  # weights of each vehicle's process and the shared one
        self._shared = np.sqrt(common)
        # N + 1 independent processes (row N: the one every vehicle shares), each started in the
        # stationary distribution: e_p ~ N(0, sigma_p^2), e_p' ~ N(0, (wn sigma_p)^2), b ~
        # N(0, sigma_b^2)
        self.n = n
        self.x = rng.standard_normal((n + 1, 3, 2)) * np.stack([self._sp, self._wn * self._sp], -1)
        self.b = rng.standard_normal((n + 1, 3)) * self._sb
        tilt = model.tilt
        if tilt is None:
            tilt = TiltError(0.0, (0.0, 0.0), (1.0, 1.0))
        if not all(0.0 <= c <= 1.0 for c in tilt.common):
            raise ValueError(f"estimator {model.name}: tilt: need 0 <= common <= 1")
        self._tilt_bias = rng.standard_normal((n, 2)) * tilt.bias_rad
        self._tilt_sigma = np.array(tilt.sigma_rad)
        self._tilt_tau = np.array(tilt.tau_s)
        self._tilt_own = np.sqrt(1.0 - np.array(tilt.common))
        self._tilt_shared = np.sqrt(np.array(tilt.common))
        # N processes, and with a shared part one more (row N, as for the position), drawn only
        # then, so that a model without one keeps its seeds' draws
        self._tilt_rows = n + 1 if any(tilt.common) else n
        self.tilt_gm = rng.standard_normal((self._tilt_rows, 2)) * self._tilt_sigma
        self._dt = math.nan
        self._phi = np.zeros((3, 2, 2))
        self._chol = np.zeros((3, 2, 2))
        self._phi_b = np.zeros(3)
        self._q_b = np.zeros(3)

    def _discretise(self, dt: float) -> None:
        for k, a in enumerate(self.model.axes):
            phi = oscillator_transition(a.wn_radps, a.zeta, dt)
            p = np.diag([a.sigma_p_m**2, (a.wn_radps * a.sigma_p_m) ** 2])
            q = p - phi @ p @ phi.T
            q = 0.5 * (q + q.T)
            # 2 x 2 Cholesky, robust to a (rounding-)singular q
            l11 = math.sqrt(max(q[0, 0], 0.0))
            l21 = q[1, 0] / l11 if l11 > 0 else 0.0
            l22 = math.sqrt(max(q[1, 1] - l21**2, 0.0))
            self._phi[k] = phi
            self._chol[k] = [[l11, 0.0], [l21, l22]]
            self._phi_b[k] = math.exp(-dt / a.tau_b_s)
            self._q_b[k] = a.sigma_b_mps * math.sqrt(1.0 - self._phi_b[k] ** 2)
        self._phi_t = np.exp(-dt / self._tilt_tau)
        self._q_t = self._tilt_sigma * np.sqrt(1.0 - self._phi_t**2)
        self._dt = dt

    def step(self, dt: float) -> None:
        """Advance every vehicle's error by ``dt`` seconds (exact discretisation)."""
        if dt != self._dt:
            self._discretise(dt)
        z = self.rng.standard_normal((self.n + 1, 3, 3))
        zt = self.rng.standard_normal((self._tilt_rows, 2))
        self.tilt_gm = self._phi_t * self.tilt_gm + self._q_t * zt
        self.x = np.einsum("aij,naj->nai", self._phi, self.x) + np.einsum(
            "aij,naj->nai", self._chol, z[..., :2]
        )
        self.b = self._phi_b * self.b + self._q_b * z[..., 2]

    @property
    def pos_err_m(self) -> NDArray[np.float64]:
        """(N, 3) position error, NED m."""
        e: NDArray[np.float64] = (
            self._own * self.x[: self.n, :, 0] + self._shared * self.x[self.n, :, 0]
        )
        return e

    @property
    def vel_err_mps(self) -> NDArray[np.float64]:
        """(N, 3) velocity error, NED m/s: ``e_p' + b + bias``."""
        v = self.x[..., 1] + self.b
        e: NDArray[np.float64] = self._own * v[: self.n] + self._shared * v[self.n] + self._bias
        return e

    @property
    def tilt_err_rad(self) -> NDArray[np.float64]:
        """(N, 2) roll and pitch error of the attitude estimate, rad (zero without a tilt
        model)."""
        gm = self._tilt_own * self.tilt_gm[: self.n]
        if self._tilt_rows > self.n:
            gm = gm + self._tilt_shared * self.tilt_gm[self.n]
        e: NDArray[np.float64] = self._tilt_bias + gm
        return e


def make(name: str, n: int, rng: np.random.Generator) -> EstimatorError | None:
    """The estimator error ``name`` (:data:`MODELS`) for ``n`` vehicles; None for ``none``.
    Raises KeyError for an unknown name."""
    model = MODELS[name]
    return None if model is None else EstimatorError(n, model, rng)
